//! Using a flow once it is computed: backward warping of an image by it
//! (bilinear, border-clamped) and the mean endpoint error between two
//! flows, for callers that carry data along a flow or score one against a
//! reference.

use rayon::prelude::*;

use super::sample::{min_rows, sample_clamped};
use super::{Flow, FlowError, Gray, check_flow, gray_dims, mismatch};

/// Warps an image by a flow (backward: out(p) = src(p + flow(p)), bilinear,
/// border-clamped) — helper for tests and callers.
pub fn warp(src: &Gray, flow: &Flow) -> Result<Gray, FlowError> {
    let (w, h) = gray_dims(src, "src.data")?;
    check_flow(flow, "flow.uv")?;
    if flow.width as usize != w {
        return Err(mismatch("flow width", w, flow.width as usize));
    }
    if flow.height as usize != h {
        return Err(mismatch("flow height", h, flow.height as usize));
    }
    if w == 0 || h == 0 {
        return Err(FlowError::Empty);
    }
    let mut data = vec![0.0; w * h];
    data.par_chunks_mut(w)
        .zip(flow.uv.par_chunks(w))
        .enumerate()
        .with_min_len(min_rows(w))
        .for_each(|(y, (row, uv))| {
            for (x, (o, d)) in row.iter_mut().zip(uv).enumerate() {
                *o = sample_clamped(&src.data, w, h, x as f32 + d[0], y as f32 + d[1]);
            }
        });
    Ok(Gray {
        width: src.width,
        height: src.height,
        data,
    })
}

/// Mean endpoint error |a(p) − b(p)| in texels over the texels where `mask`
/// is true (all texels when `None`). `Empty` when nothing is selected.
pub fn endpoint_error(a: &Flow, b: &Flow, mask: Option<&[bool]>) -> Result<f64, FlowError> {
    let n = check_flow(a, "a.uv")?;
    check_flow(b, "b.uv")?;
    if b.width != a.width {
        return Err(mismatch("flow width", a.width as usize, b.width as usize));
    }
    if b.height != a.height {
        return Err(mismatch(
            "flow height",
            a.height as usize,
            b.height as usize,
        ));
    }
    if let Some(m) = mask
        && m.len() != n
    {
        return Err(mismatch("mask", n, m.len()));
    }
    let mut sum = 0.0f64;
    let mut count = 0usize;
    for (i, (p, q)) in a.uv.iter().zip(&b.uv).enumerate() {
        if mask.is_some_and(|m| !m.get(i).copied().unwrap_or(false)) {
            continue;
        }
        let dx = f64::from(p[0]) - f64::from(q[0]);
        let dy = f64::from(p[1]) - f64::from(q[1]);
        sum += (dx * dx + dy * dy).sqrt();
        count += 1;
    }
    if count == 0 {
        return Err(FlowError::Empty);
    }
    Ok(sum / count as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warp_tiny_literal() {
        let src = Gray {
            width: 3,
            height: 2,
            data: vec![0.0, 1.0, 2.0, 10.0, 11.0, 12.0],
        };
        let flow = Flow {
            width: 3,
            height: 2,
            uv: vec![
                [1.0, 0.0],
                [0.5, 0.5],
                [1.0, 0.0],
                [0.0, -1.0],
                [-5.0, 0.0],
                [0.0, 0.25],
            ],
            confidence: vec![1.0; 6],
        };
        let out = warp(&src, &flow).expect("valid test input");
        // (0,0)+1 → 1; (1,0)+(.5,.5) → mean of 1,2,11,12 = 6.5; (2,0)+1 clamps to 2;
        // (0,1) up → 0; (1,1) far left clamps to 10; (2,1) down clamps to 12.
        let want = [1.0, 6.5, 2.0, 0.0, 10.0, 12.0];
        for (o, w) in out.data.iter().zip(want) {
            assert!((o - w).abs() < 1e-6, "{:?}", out.data);
        }
        let zero = Flow {
            uv: vec![[0.0; 2]; 6],
            ..flow.clone()
        };
        assert_eq!(warp(&src, &zero).expect("valid test input"), src);
    }

    #[test]
    fn endpoint_error_tiny_literal() {
        let f = |uv: Vec<[f32; 2]>| Flow {
            width: 2,
            height: 1,
            confidence: vec![1.0; uv.len()],
            uv,
        };
        let a = f(vec![[0.0, 0.0], [3.0, 4.0]]);
        let b = f(vec![[0.0, 0.0], [0.0, 0.0]]);
        assert_eq!(endpoint_error(&a, &b, None), Ok(2.5));
        assert_eq!(endpoint_error(&a, &b, Some(&[false, true])), Ok(5.0));
        assert_eq!(endpoint_error(&a, &a, None), Ok(0.0));
        assert_eq!(
            endpoint_error(&a, &b, Some(&[false, false])),
            Err(FlowError::Empty)
        );
        assert!(matches!(
            endpoint_error(&a, &b, Some(&[true])),
            Err(FlowError::SizeMismatch { what: "mask", .. })
        ));
    }
}
