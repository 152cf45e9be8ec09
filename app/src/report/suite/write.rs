//! The suite's files: `report.md`, `results.csv` and the plots.

use std::path::Path;

use anyhow::{Context, Result};

use super::{Reference, Row, StageRun, SuiteReport, group, groups, series};
use crate::report::plot::{Baseline, Point, Scatter, scatter};

/// One plot per (stage, size): cost against error, the front joined, the
/// default ringed, references as lines.
pub(super) fn plots(out: &Path, rows: &[Row], refs: &[Reference]) -> Result<Vec<String>> {
    let mut written = Vec::new();
    for (stage, size) in groups(rows) {
        let group = group(rows, &stage, size);
        // Filter times span three decades: plot them in log.
        let log = stage == "filters";
        let points: Vec<Point> = group
            .iter()
            .map(|r| Point {
                label: r.setting.clone(),
                x: if log {
                    r.cost.max(1e-3).log10()
                } else {
                    r.cost
                },
                y: r.error,
            })
            .collect();
        let spec = Scatter {
            title: format!("{stage} at {size}²"),
            x_label: if log {
                format!("log10 {}", group[0].cost_unit)
            } else {
                group[0].cost_unit.clone()
            },
            y_label: group[0].error_unit.clone(),
            fronts: series(&group)
                .into_iter()
                .map(|s| {
                    (0..group.len())
                        .filter(|&i| group[i].pareto && group[i].series == s)
                        .collect()
                })
                .collect(),
            default: group.iter().position(|r| r.default),
            points,
            baselines: refs
                .iter()
                .filter(|r| r.stage == stage && r.size == size)
                .map(|r| Baseline {
                    label: r.label.clone(),
                    y: r.error,
                })
                .collect(),
        };
        let name = format!("plots/{stage}_{size}.png");
        scatter(&spec, 720, 440)?
            .save(out.join(&name))
            .with_context(|| format!("writing {name}"))?;
        written.push(name);
    }
    Ok(written)
}

/// Quotes a CSV field where it needs it.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// `results.csv`: one line per row.
#[must_use]
pub fn csv(rows: &[Row]) -> String {
    let mut s = String::from(
        "stage,size,setting,series,cost,cost_unit,error,error_unit,higher_is_better,default,pareto\n",
    );
    for r in rows {
        s.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{}\n",
            r.stage,
            r.size,
            csv_field(&r.setting),
            csv_field(&r.series),
            r.cost,
            csv_field(&r.cost_unit),
            r.error,
            csv_field(&r.error_unit),
            r.higher_is_better,
            r.default,
            r.pareto
        ));
    }
    s
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.filter(|v| v.is_finite())
        .map_or_else(|| "–".into(), |v| format!("{v:.digits$}"))
}

/// `report.md`.
#[must_use]
pub fn markdown(r: &SuiteReport) -> String {
    let mut s = format!(
        "# fvv bench ({} plan)\n\nEvery stage on the built-in sample at UV {}² and {}², on {} threads, in {:.0} s. \
         Regenerate with `fvv bench{} --out <dir>`. ★ marks the default setting, ◆ a setting on the stage's \
         Pareto front of cost against error (no other setting at least as cheap and as good; filters are \
         compared at one cutoff σ at a time, since the cutoff is the artist's choice and changes the error; \
         texture formats at one bit rate at a time).\n",
        r.plan.name,
        r.plan.uv_sizes[0],
        r.plan.uv_sizes[1],
        r.threads,
        r.wall_s,
        if r.plan.name == "quick" {
            " --quick"
        } else {
            ""
        },
    );
    let failed: Vec<&StageRun> = r.stages.iter().filter(|s| s.failed.is_some()).collect();
    if !failed.is_empty() {
        s.push_str("\n## Failed stages\n\n");
        for f in failed {
            s.push_str(&format!(
                "- {} at {}²: {}\n",
                f.stage,
                f.size,
                f.failed.as_deref().unwrap_or("")
            ));
        }
    }
    let mut last_stage = String::new();
    for (stage, size) in groups(&r.rows) {
        if stage != last_stage {
            s.push_str(&format!("\n## {stage}\n"));
            last_stage.clone_from(&stage);
        }
        let group = group(&r.rows, &stage, size);
        s.push_str(&format!(
            "\n### {size}²\n\n| setting | {} | {} | |\n|---|---|---|---|\n",
            group[0].cost_unit, group[0].error_unit
        ));
        for x in &group {
            s.push_str(&format!(
                "| {} | {:.2} | {:.4} | {}{} |\n",
                x.setting,
                x.cost,
                x.error,
                if x.default { "★" } else { "" },
                if x.pareto { "◆" } else { "" }
            ));
        }
        for re in r
            .references
            .iter()
            .filter(|x| x.stage == stage && x.size == size)
        {
            s.push_str(&format!("\nBaseline, {}: {:.4}.\n", re.label, re.error));
        }
        let plot = format!("plots/{stage}_{size}.png");
        if r.plots.contains(&plot) {
            s.push_str(&format!("\n![{stage} at {size}²]({plot})\n"));
        }
    }

    s.push_str("\n## Peers (same run, same input)\n\n| peer | stage | size | setting | ours ms | peer ms | ours / peer | ours error | peer error | unit |\n|---|---|---|---|---|---|---|---|---|---|\n");
    for p in &r.peers {
        if let Some(why) = &p.missing {
            s.push_str(&format!(
                "| {} | {} | {} | missing: {} | | | | | | |\n",
                p.name, p.stage, p.size, why
            ));
        }
        for x in &p.rows {
            s.push_str(&format!(
                "| {} | {} | {} | {} | {:.2} | {:.2} | {:.2}× | {} | {} | {} |\n",
                p.name,
                p.stage,
                p.size,
                x.setting,
                x.ours_ms,
                x.peer_ms,
                x.time_ratio,
                opt(x.ours_error, 3),
                opt(x.peer_error, 3),
                x.error_unit
            ));
        }
    }
    s.push_str("\nTexrecon-style single-texture baselines: missing (not packaged for this machine; the project's \
                `best camera` reference in the render stage is the single-texture case).\n");

    s.push_str("\n## Threads\n\n| what | size | ms (all threads) | ms (1 thread) | speed-up |\n|---|---|---|---|---|\n");
    for t in &r.threads_speedup {
        s.push_str(&format!(
            "| {} | {} | {:.1} | {:.1} | {:.2}× |\n",
            t.what, t.size, t.ms, t.ms_1_thread, t.speedup
        ));
    }

    s.push_str("\n## Player (headless, 800×600, two loops)\n\n| format | upload | adapter | package MB / 10 s | render mean / p50 / p90 / p99 ms | fps | load ms | upload ms | peak RSS MB |\n|---|---|---|---|---|---|---|---|---|\n");
    for p in &r.player {
        s.push_str(&format!(
            "| {} | {} | {} | {:.1} | {:.1} / {:.1} / {:.1} / {:.1} | {:.1} | {:.1} | {:.1} | {} |\n",
            p.format,
            p.upload,
            p.adapter,
            p.mb_per_10s,
            p.render_ms[0],
            p.render_ms[1],
            p.render_ms[2],
            p.render_ms[3],
            p.fps,
            p.load_ms,
            p.upload_ms,
            opt(p.peak_rss_mb, 0)
        ));
    }

    s.push_str("\n## Memory and wall time per stage\n\nEach stage runs in a process of its own; its peak is that process's peak resident memory.\n\n| stage | size | wall s | peak RSS MB |\n|---|---|---|---|\n");
    for st in &r.stages {
        s.push_str(&format!(
            "| {} | {} | {:.1} | {} |\n",
            st.stage,
            st.size,
            st.wall_s,
            opt(st.peak_rss_mb, 0)
        ));
    }

    s.push_str(&format!(
        "\n## How cost grows (top layers + propagation, fast preset)\n\n\
         Against UV size at {} frames, and against frames at {}²:\n\n\
         | UV size | frames | layers ms/frame | propagation ms/frame | total s | peak RSS MB |\n|---|---|---|---|---|---|\n",
        r.plan.scaling_uv_frames, r.plan.scaling_frames_uv
    ));
    for p in r.scaling_size.iter().chain(&r.scaling_frames) {
        s.push_str(&format!(
            "| {} | {} | {:.1} | {:.1} | {:.2} | {} |\n",
            p.uv_size,
            p.frames,
            p.layers_ms_per_frame,
            p.propagate_ms_per_frame,
            p.total_s,
            opt(p.peak_rss_mb, 0)
        ));
    }
    s.push_str("\nFitted exponents b of cost ∝ xᵇ (1 = linear):\n\n| x | layers ms/frame | propagation ms/frame | total time | peak memory |\n|---|---|---|---|---|\n");
    for l in &r.laws {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            l.over,
            opt(Some(l.layers_time), 2),
            opt(Some(l.propagate_time), 2),
            opt(Some(l.total_time), 2),
            opt(l.memory, 2)
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::suite::row;

    #[test]
    fn csv_quotes_what_needs_it() {
        let rows = [row(
            "a",
            1,
            "x, \"y\"".into(),
            (1.5, "ms"),
            (2.0, "dB"),
            true,
            true,
        )];
        let s = csv(&rows);
        let line = s.lines().nth(1).expect("a data line");
        assert_eq!(line, "a,1,\"x, \"\"y\"\"\",,1.5,ms,2,dB,true,true,false");
    }
}
