//! `fvv bench filters`: run time and error of the detail-map filters
//! (`fvv_core::detail`) on the built-in sample's exact surface.
//!
//! Input: the figure's exact linear albedo on its UV atlas
//! (`fvv_samples::surface_truth`), zero off the charts, with its exact
//! labels. Per size, filter method and cutoff σ: the median time of
//! `split_detail` beside a plain copy of the image timed in the same run
//! (and the direct filter's time where it ran), and the error of the
//! detail against the true detail.
//!
//! **True detail.** The sample's materials are a base colour with fine
//! patterns on it, so the detail a perfect split keeps is the albedo minus
//! the mean albedo of its region: one material on one chart (a 4-connected
//! component of the label map). This truth does not depend on σ or on any
//! filter. It counts the shoes' soles, a large region of atypical colour,
//! as detail, which no cutoff up to 32 texels keeps; that error is the same
//! for every method.
//!
//! **Errors.** The *boundary band* is every labelled texel within 3 texels
//! (Chebyshev) of a texel of another label or off the charts: material
//! boundaries and chart edges. There the report gives the RMS of the detail
//! and of the true detail, and the RMS of their difference (halo and
//! ringing energy). Away from the band: the correlation of detail with true
//! detail (pooled over the three channels; 1 is perfect) and the RMS
//! difference (detail kept). `rms_vs_direct` is the RMS difference from the
//! direct filter's detail at the same σ, where that ran.
//!
//! Methods: `direct` (the 3σ reference), `fast` (the default recursive
//! filter), `fft` (the paper's whole-image high-pass), and `fast+seam`,
//! `fft+seam`: the same after the seam-aware gutter fill
//! (`fvv_core::detail::SeamFill`, default width), whose time is reported
//! apart. The direct filter's cost grows with σ: a combination whose
//! predicted time (from its last run, linear in σ and in texels) exceeds
//! the budget is skipped and says so.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use glam::Vec3;
use serde::Serialize;

use fvv_core::detail::{DetailFilter, DetailParams, SeamFill, split_detail};

use super::median;
use super::plot::{Point, Scatter, scatter};

/// Half-width of the boundary band, texels.
pub const BAND: usize = 3;

/// A filter method of the bench.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Direct 3σ convolution per material.
    Direct,
    /// The default recursive filter per material.
    Fast,
    /// The whole-image FFT high-pass.
    Fft,
    /// `Fast` after the seam-aware gutter fill.
    #[serde(rename = "fast+seam")]
    FastSeam,
    /// `Fft` after the seam-aware gutter fill.
    #[serde(rename = "fft+seam")]
    FftSeam,
}

impl Method {
    /// Every method, the reference first.
    pub const ALL: [Method; 5] = [
        Method::Direct,
        Method::Fast,
        Method::Fft,
        Method::FastSeam,
        Method::FftSeam,
    ];

    /// The name in tables and JSON.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Method::Direct => "direct",
            Method::Fast => "fast",
            Method::Fft => "fft",
            Method::FastSeam => "fast+seam",
            Method::FftSeam => "fft+seam",
        }
    }

    fn filter(self) -> DetailFilter {
        match self {
            Method::Direct => DetailFilter::MaskedGaussianDirect,
            Method::Fast | Method::FastSeam => DetailFilter::MaskedGaussian,
            Method::Fft | Method::FftSeam => DetailFilter::Fft,
        }
    }

    fn seam(self) -> bool {
        matches!(self, Method::FastSeam | Method::FftSeam)
    }
}

/// What `fvv bench filters` measures.
#[derive(Debug, Clone, PartialEq)]
pub struct FiltersParams {
    /// Atlas sizes (square).
    pub sizes: Vec<u32>,
    /// Cutoffs σ in texels.
    pub sigmas: Vec<f32>,
    /// Methods.
    pub methods: Vec<Method>,
    /// Timed runs per combination (the median is reported); runs of over a
    /// second are not repeated.
    pub runs: usize,
    /// Combinations predicted to take longer than this, in seconds, are
    /// skipped.
    pub budget_s: f64,
}

impl Default for FiltersParams {
    fn default() -> Self {
        Self {
            sizes: vec![1024, 2048],
            sigmas: vec![2.0, 4.0, 8.0, 16.0, 32.0],
            methods: Method::ALL.to_vec(),
            runs: 3,
            budget_s: 10.0,
        }
    }
}

/// Error of one detail map against the true detail.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DetailError {
    /// RMS of the detail in the boundary band.
    pub band_rms: f64,
    /// RMS of the true detail in the band.
    pub band_true_rms: f64,
    /// RMS of (detail − true detail) in the band: halo and ringing.
    pub band_rms_error: f64,
    /// Correlation of detail and true detail away from the band.
    pub interior_correlation: f64,
    /// RMS of (detail − true detail) away from the band.
    pub interior_rms_error: f64,
}

/// One method at one σ.
#[derive(Debug, Clone, Serialize)]
pub struct FilterRow {
    /// The method's name.
    pub method: &'static str,
    /// Cutoff σ, texels.
    pub sigma: f32,
    /// Why it did not run, if it did not.
    pub skipped: Option<String>,
    /// Median time of `split_detail`, ms.
    pub ms: Option<f64>,
    /// Runs timed.
    pub runs: usize,
    /// This time over the copy baseline's.
    pub vs_copy: Option<f64>,
    /// The direct filter's time over this one's (same size and σ).
    pub speedup_vs_direct: Option<f64>,
    /// Error against the true detail.
    pub error: Option<DetailError>,
    /// RMS difference from the direct filter's detail, all labelled texels.
    pub rms_vs_direct: Option<f64>,
}

/// Everything at one atlas size.
#[derive(Debug, Clone, Serialize)]
pub struct SizeReport {
    /// Atlas side, texels.
    pub size: u32,
    /// Materials in the label map.
    pub materials: usize,
    /// Labelled texels (the charts).
    pub labelled_texels: usize,
    /// Texels in the boundary band.
    pub band_texels: usize,
    /// Texels each masked filter runs over: the sum of the materials'
    /// bounding boxes.
    pub masked_texels: usize,
    /// Median time of copying the image (the baseline), ms.
    pub copy_ms: f64,
    /// Planning the seam fill (once per atlas), ms.
    pub seam_plan_ms: f64,
    /// Applying it to one map, ms.
    pub seam_apply_ms: f64,
    /// Gutter texels it fills, and how many from across a seam.
    pub seam_texels: [usize; 2],
    /// The rows, by method then σ.
    pub rows: Vec<FilterRow>,
}

/// The whole bench.
#[derive(Debug, Clone, Serialize)]
pub struct FiltersReport {
    /// Always "filters".
    pub bench: &'static str,
    /// Threads of the pool.
    pub threads: usize,
    /// Budget for one combination, s.
    pub budget_s: f64,
    /// Half-width of the boundary band, texels.
    pub band: usize,
    /// How the true detail is defined.
    pub truth: &'static str,
    /// One report per size.
    pub sizes: Vec<SizeReport>,
}

const TRUTH: &str = "albedo minus the mean albedo of its region (one material on one chart, \
                     a 4-connected component of the exact label map)";

/// Runs the bench and writes `table.md`, `report.json`, `labels_<size>.png`
/// (and `.raw`: one byte per texel) and `plot_<size>.png` (log₁₀ ms
/// against the band's RMS error) to `out`.
pub fn run(p: &FiltersParams, out: &Path) -> Result<FiltersReport> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut sizes = Vec::new();
    for &size in &p.sizes {
        let r = run_size(p, size, out)?;
        scatter(&plot_spec(&r), 720, 460)?.save(out.join(format!("plot_{size}.png")))?;
        sizes.push(r);
    }
    let report = FiltersReport {
        bench: "filters",
        threads: rayon::current_num_threads(),
        budget_s: p.budget_s,
        band: BAND,
        truth: TRUTH,
        sizes,
    };
    std::fs::write(out.join("table.md"), table(&report))?;
    super::write_json(&out.join("report.json"), &report)?;
    Ok(report)
}

/// The median of `runs` timings of `f` in ms (one only if the first takes
/// over a second), and its last result.
fn time<T>(runs: usize, mut f: impl FnMut() -> Result<T>) -> Result<(f64, usize, T)> {
    let mut ms = Vec::new();
    loop {
        let t = Instant::now();
        let r = f()?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        if ms.len() >= runs.max(1) || ms[0] > 1e3 {
            return Ok((median(&ms), ms.len(), r));
        }
    }
}

fn run_size(p: &FiltersParams, size: u32, out: &Path) -> Result<SizeReport> {
    let truth = fvv_samples::surface_truth(size);
    let labels = truth.labels.ids.clone();
    fvv_core::labels::write_label_png(&out.join(format!("labels_{size}.png")), &truth.labels)?;
    // Raw ids too, one byte per texel, for scripts (tests/benches/cv2_gaussian.py).
    std::fs::write(out.join(format!("labels_{size}.raw")), &labels)?;
    let image: Vec<Vec3> = truth
        .albedo
        .iter()
        .zip(&labels)
        .map(|(&a, &l)| if l == 0 { Vec3::ZERO } else { a })
        .collect();
    let n = size as usize;
    let true_detail = region_detail(&image, &labels, n, n);
    let band = boundary_band(&labels, n, n, BAND);
    let figure = fvv_samples::Figure::new();
    let t = Instant::now();
    let seam = SeamFill::new(figure.topology(), size, size);
    let seam_plan_ms = t.elapsed().as_secs_f64() * 1e3;
    let (mut seam_image, mut seam_labels) = (image.clone(), labels.clone());
    let t = Instant::now();
    seam.apply(&mut seam_image, &mut seam_labels)?;
    let seam_apply_ms = t.elapsed().as_secs_f64() * 1e3;
    let (copy_ms, _, _) = time(p.runs.max(5), || Ok(std::hint::black_box(image.clone())))?;
    let mut rows = Vec::new();
    // The direct filter's detail and time per σ, for the other rows.
    let mut direct: Vec<(f32, f64, Vec<Vec3>)> = Vec::new();
    let mut last_direct: Option<(f32, u32, f64)> = None;
    let methods: Vec<Method> = Method::ALL
        .into_iter()
        .filter(|m| p.methods.contains(m))
        .collect();
    for method in methods {
        for &sigma in &p.sigmas {
            let mut row = FilterRow {
                method: method.name(),
                sigma,
                skipped: None,
                ms: None,
                runs: 0,
                vs_copy: None,
                speedup_vs_direct: None,
                error: None,
                rms_vs_direct: None,
            };
            if method == Method::Direct
                && let Some((s0, n0, ms0)) = last_direct
            {
                let predicted =
                    ms0 * f64::from(sigma / s0) * (f64::from(size) / f64::from(n0)).powi(2);
                if predicted > p.budget_s * 1e3 {
                    row.skipped = Some(format!(
                        "predicted {:.0} s (from {:.1} s at σ {s0}, {n0}²) is over the {} s budget",
                        predicted / 1e3,
                        ms0 / 1e3,
                        p.budget_s
                    ));
                    rows.push(row);
                    continue;
                }
            }
            let (img, lab) = if method.seam() {
                (&seam_image, &seam_labels)
            } else {
                (&image, &labels)
            };
            let params = DetailParams {
                filter: method.filter(),
                sigma,
            };
            let (ms, runs, split) =
                time(p.runs, || Ok(split_detail(img, lab, size, size, &params)?))?;
            let detail = split.detail;
            let reference = direct.iter().find(|d| d.0 == sigma);
            row.ms = Some(ms);
            row.runs = runs;
            row.vs_copy = Some(ms / copy_ms.max(1e-6));
            row.speedup_vs_direct = reference.map(|d| d.1 / ms);
            row.error = Some(score(&detail, &true_detail, &labels, &band));
            row.rms_vs_direct = reference.map(|d| rms_diff(&detail, &d.2, &labels));
            if method == Method::Direct {
                last_direct = Some((sigma, size, ms));
                direct.push((sigma, ms, detail));
            }
            rows.push(row);
        }
    }
    let mut present = [false; 256];
    for &l in &labels {
        present[l as usize] = true;
    }
    Ok(SizeReport {
        size,
        materials: present[1..].iter().filter(|&&b| b).count(),
        labelled_texels: labels.iter().filter(|&&l| l != 0).count(),
        band_texels: band.iter().filter(|&&b| b).count(),
        masked_texels: masked_texels(&labels, n),
        copy_ms,
        seam_plan_ms,
        seam_apply_ms,
        seam_texels: [seam.len(), seam.across_seams()],
        rows,
    })
}

/// Sum over materials of their bounding boxes' areas.
fn masked_texels(labels: &[u8], w: usize) -> usize {
    let mut b = [[usize::MAX, usize::MAX, 0, 0]; 256];
    for (i, &l) in labels.iter().enumerate() {
        let (x, y) = (i % w, i / w);
        let e = &mut b[l as usize];
        *e = [e[0].min(x), e[1].min(y), e[2].max(x + 1), e[3].max(y + 1)];
    }
    b[1..]
        .iter()
        .filter(|e| e[0] != usize::MAX)
        .map(|e| (e[2] - e[0]) * (e[3] - e[1]))
        .sum()
}

/// The true detail: each labelled texel minus the mean of its region (a
/// 4-connected component of one label); zero off the charts.
#[must_use]
pub fn region_detail(image: &[Vec3], labels: &[u8], w: usize, h: usize) -> Vec<Vec3> {
    let mut region = vec![u32::MAX; w * h];
    let mut means: Vec<Vec3> = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if labels[start] == 0 || region[start] != u32::MAX {
            continue;
        }
        let id = means.len() as u32;
        let (mut sum, mut count) = (glam::DVec3::ZERO, 0usize);
        region[start] = id;
        stack.push(start);
        while let Some(i) = stack.pop() {
            sum += image[i].as_dvec3();
            count += 1;
            let (x, y) = (i % w, i / w);
            let mut visit = |j: usize| {
                if labels[j] == labels[i] && region[j] == u32::MAX {
                    region[j] = id;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        means.push((sum / count as f64).as_vec3());
    }
    image
        .iter()
        .zip(&region)
        .map(|(&v, &r)| means.get(r as usize).map_or(Vec3::ZERO, |&m| v - m))
        .collect()
}

/// Labelled texels within `radius` texels (Chebyshev) of a texel with
/// another label (off the charts counts as one) or of the map's border.
#[must_use]
pub fn boundary_band(labels: &[u8], w: usize, h: usize, radius: usize) -> Vec<bool> {
    let lab = |x: i64, y: i64| -> Option<u8> {
        (x >= 0 && y >= 0 && x < w as i64 && y < h as i64)
            .then(|| labels[y as usize * w + x as usize])
    };
    // Texels next to a change, then dilated by radius − 1 so that the band
    // is `radius` texels deep on each side.
    let edge: Vec<bool> = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            let l = labels[i];
            [(1, 0), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .any(|&(dx, dy)| lab(x + dx, y + dy) != Some(l))
        })
        .collect();
    let r = radius.saturating_sub(1);
    let mut rows = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r + 1).min(w));
            rows[y * w + x] = edge[y * w + a..y * w + b].iter().any(|&e| e);
        }
    }
    (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            labels[i] != 0 && (y.saturating_sub(r)..(y + r + 1).min(h)).any(|yy| rows[yy * w + x])
        })
        .collect()
}

fn score(detail: &[Vec3], truth: &[Vec3], labels: &[u8], band: &[bool]) -> DetailError {
    #[derive(Default)]
    struct Acc {
        n: f64,
        dd: f64,
        tt: f64,
        ee: f64,
        d: f64,
        t: f64,
        dt: f64,
    }
    let (mut b, mut a) = (Acc::default(), Acc::default());
    for i in 0..detail.len() {
        if labels[i] == 0 {
            continue;
        }
        let acc = if band[i] { &mut b } else { &mut a };
        for c in 0..3 {
            let (d, t) = (f64::from(detail[i][c]), f64::from(truth[i][c]));
            acc.n += 1.0;
            acc.dd += d * d;
            acc.tt += t * t;
            acc.ee += (d - t) * (d - t);
            acc.d += d;
            acc.t += t;
            acc.dt += d * t;
        }
    }
    let rms = |s: f64, n: f64| (s / n.max(1.0)).sqrt();
    let n = a.n.max(1.0);
    let cov = a.dt / n - (a.d / n) * (a.t / n);
    let vd = a.dd / n - (a.d / n).powi(2);
    let vt = a.tt / n - (a.t / n).powi(2);
    DetailError {
        band_rms: rms(b.dd, b.n),
        band_true_rms: rms(b.tt, b.n),
        band_rms_error: rms(b.ee, b.n),
        interior_correlation: if vd > 0.0 && vt > 0.0 {
            cov / (vd * vt).sqrt()
        } else {
            0.0
        },
        interior_rms_error: rms(a.ee, a.n),
    }
}

fn rms_diff(a: &[Vec3], b: &[Vec3], labels: &[u8]) -> f64 {
    let (mut s, mut n) = (0.0f64, 0.0f64);
    for ((x, y), &l) in a.iter().zip(b).zip(labels) {
        if l != 0 {
            s += f64::from((*x - *y).length_squared());
            n += 3.0;
        }
    }
    (s / n.max(1.0)).sqrt()
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".into(), |v| format!("{v:.digits$}"))
}

/// The report as markdown: one table per size.
#[must_use]
pub fn table(r: &FiltersReport) -> String {
    let mut t = format!(
        "Detail filters on the sample's exact albedo, {} threads. True detail: {}. \
         Band: labelled texels within {} texels of a material boundary or chart edge.\n",
        r.threads, r.truth, r.band
    );
    for s in &r.sizes {
        t.push_str(&format!(
            "\n### {0}² atlas: {1} materials, {2} labelled texels, {3} in the band; masked filters run over {4} texels; copy {5:.2} ms; seam fill: plan {6:.0} ms, apply {7:.1} ms, {8} gutter texels ({9} across seams)\n\n",
            s.size,
            s.materials,
            s.labelled_texels,
            s.band_texels,
            s.masked_texels,
            s.copy_ms,
            s.seam_plan_ms,
            s.seam_apply_ms,
            s.seam_texels[0],
            s.seam_texels[1],
        ));
        t.push_str("| method | σ | ms | × copy | speed-up vs direct | band RMS (true) | band RMS error | interior corr. | interior RMS error | RMS vs direct |\n|---|---|---|---|---|---|---|---|---|---|\n");
        for row in &s.rows {
            if let Some(why) = &row.skipped {
                t.push_str(&format!(
                    "| {} | {} | skipped: {why} | | | | | | | |\n",
                    row.method, row.sigma
                ));
                continue;
            }
            let e = row.error;
            t.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} ({}) | {} | {} | {} | {} |\n",
                row.method,
                row.sigma,
                opt(row.ms, 1),
                opt(row.vs_copy, 0),
                opt(row.speedup_vs_direct, 1),
                opt(e.map(|e| e.band_rms), 4),
                opt(e.map(|e| e.band_true_rms), 4),
                opt(e.map(|e| e.band_rms_error), 4),
                opt(e.map(|e| e.interior_correlation), 3),
                opt(e.map(|e| e.interior_rms_error), 4),
                opt(row.rms_vs_direct, 5),
            ));
        }
    }
    t
}

fn plot_spec(s: &SizeReport) -> Scatter {
    let rows: Vec<(&FilterRow, Point)> = s
        .rows
        .iter()
        .filter_map(|r| {
            Some((
                r,
                Point {
                    label: format!("{} {}", r.method, r.sigma),
                    x: r.ms?.max(1e-3).log10(),
                    y: r.error?.band_rms_error,
                },
            ))
        })
        .collect();
    // The cutoff is the artist's choice and the error depends on it: the
    // methods are compared at one σ at a time.
    let mut sigmas: Vec<f32> = rows.iter().map(|(r, _)| r.sigma).collect();
    sigmas.sort_by(f32::total_cmp);
    sigmas.dedup();
    let fronts = sigmas
        .iter()
        .map(|&sigma| {
            let idx: Vec<usize> = (0..rows.len())
                .filter(|&i| rows[i].0.sigma == sigma)
                .collect();
            let pts: Vec<Point> = idx.iter().map(|&i| rows[i].1.clone()).collect();
            super::plot::pareto_front(&pts, false)
                .into_iter()
                .map(|k| idx[k])
                .collect()
        })
        .collect();
    let points: Vec<Point> = rows.into_iter().map(|(_, p)| p).collect();
    Scatter {
        title: format!("Detail filters at {}²: time against halo", s.size),
        x_label: "log10 ms per split".into(),
        y_label: format!("RMS error within {BAND} texels of boundaries"),
        fronts,
        default: None,
        points,
        baselines: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn region_detail_removes_each_regions_mean() {
        // Two regions of label 1 (apart) and one of label 2 between them.
        let labels = [1u8, 1, 2, 2, 1, 1];
        let image = [1.0f32, 3.0, 10.0, 20.0, 5.0, 7.0].map(Vec3::splat);
        let d = region_detail(&image, &labels, 6, 1);
        let want = [-1.0f32, 1.0, -5.0, 5.0, -1.0, 1.0];
        for (got, want) in d.iter().zip(want) {
            assert!((got.x - want).abs() < 1e-6, "{got} vs {want}");
        }
    }

    #[test]
    fn band_is_three_texels_deep_on_both_sides() {
        // 20 × 9: label 1 on x < 10, label 2 on x ≥ 10. The map's border
        // counts too, so look at the middle row, away from it.
        let (w, h) = (20, 9);
        let labels: Vec<u8> = (0..w * h).map(|i| if i % w < 10 { 1 } else { 2 }).collect();
        let band = boundary_band(&labels, w, h, 3);
        let row: Vec<bool> = band[4 * w..5 * w].to_vec();
        assert!(band[..w].iter().all(|&b| b) && !band[4 * w + 5]);
        assert_eq!(
            &row[4..16],
            &[
                false, false, false, true, true, true, true, true, true, false, false, false
            ]
        );
    }

    #[test]
    fn score_of_the_truth_is_perfect() {
        let t: Vec<Vec3> = (0..40)
            .map(|i| Vec3::new(i as f32 * 0.1 - 2.0, 0.3, -0.2))
            .collect();
        let labels = vec![1u8; 40];
        let band: Vec<bool> = (0..40).map(|i| i < 5).collect();
        let e = score(&t, &t, &labels, &band);
        assert_eq!(e.band_rms_error, 0.0);
        assert!((e.interior_correlation - 1.0).abs() < 1e-9);
        let zero = vec![Vec3::ZERO; 40];
        let e = score(&zero, &t, &labels, &band);
        assert_eq!(e.interior_correlation, 0.0);
        assert!((e.band_rms_error - e.band_true_rms).abs() < 1e-12);
    }

    #[test]
    fn a_small_bench_runs_and_keeps_the_ordering() {
        // 128² at one σ: every method runs, the masked filters beat the FFT
        // at the boundaries, and the fast filter is close to the direct one.
        let dir = tempfile::tempdir().expect("temporary folder");
        let p = FiltersParams {
            sizes: vec![128],
            sigmas: vec![2.0],
            runs: 1,
            ..FiltersParams::default()
        };
        let r = run(&p, dir.path()).expect("bench");
        let rows = &r.sizes[0].rows;
        assert_eq!(rows.len(), 5);
        let get = |m: &str| {
            rows.iter()
                .find(|r| r.method == m)
                .and_then(|r| r.error)
                .expect(m)
        };
        assert!(get("fast").band_rms_error < 0.8 * get("fft").band_rms_error);
        let fast = rows.iter().find(|r| r.method == "fast").expect("fast");
        assert!(fast.rms_vs_direct.expect("vs direct") < 0.01);
        for f in [
            "table.md",
            "report.json",
            "plot_128.png",
            "labels_128.png",
            "labels_128.raw",
        ] {
            assert!(dir.path().join(f).exists(), "{f}");
        }
    }
}
