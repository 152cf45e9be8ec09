//! Writes the default built-in sample and prints how long it took, the mesh
//! size and the material shares of the label map.
//!
//! `cargo run -p fvv-samples --example sample_timing -- [DIR] [--proxy]`
//! (DIR defaults to a temporary folder that is removed afterwards).

use std::time::Instant;

use fvv_samples::{Figure, MATERIALS, SampleParams, write_sample};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let proxy = args.iter().any(|a| a == "--proxy");
    let tmp = tempfile::tempdir()?;
    let dir = args
        .iter()
        .find(|a| !a.starts_with("--"))
        .map_or_else(|| tmp.path().to_path_buf(), std::path::PathBuf::from);
    let params = SampleParams {
        proxy,
        ..SampleParams::default()
    };

    let fig = Figure::new();
    let topo = fig.topology();
    println!(
        "figure: {} vertices, {} texture coordinates, {} triangles",
        topo.vertex_count,
        topo.uvs.len(),
        topo.tris.len()
    );

    let start = Instant::now();
    write_sample(&dir, &params, &|_, _| {})?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "wrote {} frames ({}² images, {}² labels, proxy {}) to {} in {secs:.2} s",
        params.frames,
        params.image_size,
        params.uv_size,
        params.proxy,
        dir.display()
    );

    let last = params.frames - 1;
    for frame in [0, last] {
        let path = dir.join(format!("labels_uv/frame_{frame:04}.png"));
        let map = fvv_core::labels::read_label_png(&path)?;
        let labelled = map.ids.iter().filter(|&&v| v != 0).count();
        print!(
            "frame {frame}: {:.1} % of texels labelled;",
            100.0 * labelled as f64 / map.ids.len() as f64
        );
        for (id, name) in MATERIALS {
            let n = map.ids.iter().filter(|&&v| v == id).count();
            print!(" {name} {:.1} %", 100.0 * n as f64 / labelled as f64);
        }
        println!();
    }
    Ok(())
}
