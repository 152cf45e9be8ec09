//! `fvv bench --quick`: the whole report builds, every stage runs, and what
//! it reports holds together (fronts, defaults, CSV against JSON, the cost
//! laws, the peers measured or said to be missing).

use std::collections::BTreeMap;
use std::process::Command;

use serde_json::Value;

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

#[test]
fn quick_report_builds_and_holds_together() {
    let dir = tempfile::tempdir().expect("temporary folder");
    let out = dir.path().join("bench");
    let done = Command::new(env!("CARGO_BIN_EXE_fvv"))
        .args(["bench", "--quick", "--out"])
        .arg(&out)
        .output()
        .expect("fvv runs");
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert!(done.status.success(), "fvv bench --quick failed:\n{stderr}");

    for file in ["report.md", "results.json", "results.csv"] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    let r: Value =
        serde_json::from_slice(&std::fs::read(out.join("results.json")).expect("results.json"))
            .expect("results.json parses");

    // Every stage ran, each in its own process that reported its memory.
    let stages = r["stages"].as_array().expect("stages");
    for s in stages {
        assert!(s["failed"].is_null(), "stage failed: {s}");
        assert!(f(&s["peak_rss_mb"]) > 1.0, "no peak memory: {s}");
    }

    // Rows: finite, one default per (stage, size), a non-empty front that
    // holds the best-scoring setting.
    let rows = r["rows"].as_array().expect("rows");
    let mut groups: BTreeMap<(String, u64), Vec<&Value>> = BTreeMap::new();
    for row in rows {
        assert!(
            f(&row["cost"]).is_finite() && f(&row["cost"]) >= 0.0,
            "{row}"
        );
        assert!(f(&row["error"]).is_finite(), "{row}");
        let key = (
            row["stage"].as_str().expect("stage").to_string(),
            row["size"].as_u64().expect("size"),
        );
        groups.entry(key).or_default().push(row);
    }
    let sizes = [128, 256];
    for stage in [
        "render",
        "layers",
        "propagate",
        "flow",
        "filters",
        "compression",
    ] {
        for size in sizes {
            assert!(
                groups.contains_key(&(stage.to_string(), size)),
                "no {stage} rows at {size}²"
            );
        }
    }
    assert!(groups.contains_key(&("player".to_string(), 256)));
    for ((stage, size), g) in &groups {
        let defaults = g.iter().filter(|x| x["default"] == true).count();
        assert_eq!(defaults, 1, "{stage} at {size}²: {defaults} defaults");
        let higher = g[0]["higher_is_better"] == true;
        let best = g
            .iter()
            .max_by(|a, b| {
                let (ea, eb) = (f(&a["error"]), f(&b["error"]));
                let o = if higher {
                    ea.total_cmp(&eb)
                } else {
                    eb.total_cmp(&ea)
                };
                // Of equal scores, the cheaper is on the front.
                o.then(f(&b["cost"]).total_cmp(&f(&a["cost"])))
            })
            .expect("a row");
        assert_eq!(
            best["pareto"], true,
            "{stage} at {size}²: the best is off the front"
        );
        // No front row is beaten outright by another row of its series.
        for a in g.iter().filter(|x| x["pareto"] == true) {
            for b in g.iter().filter(|b| b["series"] == a["series"]) {
                let better = if higher {
                    f(&b["error"]) > f(&a["error"])
                } else {
                    f(&b["error"]) < f(&a["error"])
                };
                assert!(
                    !(f(&b["cost"]) < f(&a["cost"]) && better),
                    "{stage} at {size}²: {a} is on the front but {b} beats it"
                );
            }
        }
    }

    // Values in their ranges, against their baselines.
    for row in rows {
        let (stage, e) = (row["stage"].as_str().unwrap_or(""), f(&row["error"]));
        match stage {
            "propagate" => assert!((0.5..=1.0).contains(&e), "{row}"),
            "render" | "layers" => assert!((20.0..60.0).contains(&e), "{row}"),
            "compression" => assert!(e > 25.0, "{row}"),
            _ => {}
        }
    }
    let refs = r["references"].as_array().expect("references");
    let no_motion = refs
        .iter()
        .find(|x| x["stage"] == "flow" && x["size"] == 256)
        .expect("the flow's no-motion error");
    let medium = groups[&("flow".to_string(), 256)]
        .iter()
        .find(|x| x["setting"] == "medium")
        .expect("the medium preset");
    assert!(
        f(&medium["error"]) < 0.5 * f(&no_motion["error"]),
        "flow {medium} against no motion {no_motion}"
    );

    // The CSV holds the same rows.
    let csv = std::fs::read_to_string(out.join("results.csv")).expect("results.csv");
    assert_eq!(csv.lines().count(), rows.len() + 1);

    // Plots: one per group, each a real PNG.
    let plots = r["plots"].as_array().expect("plots");
    assert_eq!(plots.len(), groups.len());
    for p in plots {
        let img = image::open(out.join(p.as_str().expect("a path"))).expect("a PNG");
        assert!(img.width() >= 320 && img.height() >= 200);
    }

    // Cost laws: three sizes and three lengths; the whole sequence's time
    // grows with its frames (about linearly), the peak memory much less.
    assert_eq!(r["scaling_size"].as_array().map(Vec::len), Some(3));
    assert_eq!(r["scaling_frames"].as_array().map(Vec::len), Some(3));
    let frames = r["laws"]
        .as_array()
        .and_then(|l| l.iter().find(|x| x["over"] == "frames"))
        .expect("the law over frames");
    let t = f(&frames["total_time"]);
    assert!((0.5..1.5).contains(&t), "total time ∝ frames^{t}");

    // Peers: each measured with rows, or missing with a reason.
    let peers = r["peers"].as_array().expect("peers");
    for name in ["opencv DIS", "opencv GaussianBlur", "astcenc"] {
        let mine: Vec<&Value> = peers.iter().filter(|p| p["name"] == name).collect();
        assert_eq!(mine.len(), 2, "{name} at both sizes");
        for p in mine {
            let missing = p["missing"].as_str();
            let rows = p["rows"].as_array().map_or(0, Vec::len);
            assert!(
                missing.is_some_and(|m| !m.is_empty()) != (rows > 0),
                "{name}: neither measured nor said missing: {p}"
            );
        }
    }

    // The report names every stage and shows its plots.
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    for stage in [
        "render",
        "layers",
        "propagate",
        "flow",
        "filters",
        "compression",
        "player",
    ] {
        assert!(
            md.contains(&format!("## {stage}\n")),
            "report.md lacks {stage}"
        );
    }
    assert!(md.contains("](plots/flow_256.png)"));
}
