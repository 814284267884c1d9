//! `DIR/report.md`: every result in one table over variants × seeds, the mean per
//! variant, core-hours spent and an estimate for what is pending, and one picture
//! of the loss curves per variant (`DIR/report/<variant>.png`).
use crate::status::{status, State, SweepStatus};
use crate::sweep::Sweep;
use a3rnn_train::metrics_log::read_csv;
use a3rnn_train::plot::{plot_panels, Panel};
use anyhow::Result;
use std::fmt::Write as _;

/// Cost figures of a sweep.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Cost {
    /// Core-hours of the finished jobs (`result.json`'s `core_seconds`).
    pub spent_core_hours: f64,
    /// Core-hours the epochs not yet done would take at the finished jobs' mean
    /// core-seconds per epoch of their variant (all variants' mean when a variant
    /// has none finished); `None` before any job is done.
    pub pending_core_hours: Option<f64>,
    /// Mean core-seconds per job over the finished ones.
    pub per_job_core_seconds: Option<f64>,
}

/// The cost of a sweep as its status stands.
pub fn cost(st: &SweepStatus) -> Cost {
    let done: Vec<_> = st.jobs.iter().filter_map(|j| j.result.as_ref()).collect();
    let spent: f64 = done.iter().map(|r| r.core_seconds).sum();
    let per_epoch = |variant: Option<&str>| {
        let rs: Vec<_> = done
            .iter()
            .filter(|r| variant.is_none_or(|v| r.variant == v))
            .collect();
        let epochs: u64 = rs.iter().map(|r| r.epochs).sum();
        (epochs > 0).then(|| rs.iter().map(|r| r.core_seconds).sum::<f64>() / epochs as f64)
    };
    let all = per_epoch(None);
    let pending = all.map(|all| {
        st.jobs
            .iter()
            .filter(|j| j.state != State::Done)
            .map(|j| {
                let rate = per_epoch(Some(&j.variant)).unwrap_or(all);
                rate * j.epochs.saturating_sub(j.epochs_done) as f64
            })
            // `+ 0.0`: an empty f64 sum is −0.0, which prints as "-0.0000".
            .sum::<f64>()
            / 3600.0
            + 0.0
    });
    Cost {
        // `+ 0.0`: an empty sum is −0.0 (above).
        spent_core_hours: spent / 3600.0 + 0.0,
        pending_core_hours: pending,
        per_job_core_seconds: (!done.is_empty()).then(|| spent / done.len() as f64),
    }
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, var.sqrt())
}

/// Write `DIR/report.md` and the per-variant pictures; returns the report's text.
pub fn write_report(sweep: &Sweep) -> Result<String> {
    let st = status(sweep);
    let c = cost(&st);
    let spec = &sweep.spec;
    let mut md = String::new();
    let _ = writeln!(md, "# Sweep `{}`\n", spec.name);
    let _ = writeln!(
        md,
        "{} jobs ({} variants × {} seeds, {} epochs each): {} done, {} running, {} failed, {} pending. \
         Spec: `spec.toml`; per job: `jobs/<id>/`.\n",
        st.jobs.len(),
        spec.variants.len(),
        spec.seeds.len(),
        spec.epochs,
        st.counts.done,
        st.counts.running,
        st.counts.failed,
        st.counts.pending
    );
    let _ = writeln!(md, "## Cost\n");
    let _ = writeln!(
        md,
        "- spent: {:.4} core-hours over {} finished jobs{}",
        c.spent_core_hours,
        st.counts.done,
        c.per_job_core_seconds
            .map_or(String::new(), |s| format!(" ({s:.1} core-s per job)"))
    );
    let _ = writeln!(
        md,
        "- pending: {}\n",
        c.pending_core_hours.map_or(
            "no estimate before a job is done".to_string(),
            |h| format!(
                "{h:.4} core-hours estimated (the finished jobs' core-seconds per epoch × epochs left)"
            )
        )
    );
    let _ = writeln!(md, "## Results (last epoch)\n");
    let _ = writeln!(
        md,
        "| variant | seed | state | epochs | total | body | TD px to cube | TD ≤ 3 px | TD entropy | BU px to cube | core-s | attempts | id |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for j in &st.jobs {
        match &j.result {
            Some(r) => {
                let _ = writeln!(
                    md,
                    "| {} | {} | done | {} | {:.4e} | {:.4e} | {:.2} | {:.0} % | {:.3} | {:.2} | {:.1} | {} | `{}` |",
                    j.variant,
                    j.seed,
                    r.epochs,
                    r.loss.total,
                    r.loss.body,
                    r.attn.td_px_dist,
                    100.0 * r.attn.td_within_3px,
                    r.attn.td_entropy,
                    r.attn.bu_px_dist,
                    r.core_seconds,
                    r.attempts,
                    j.id
                );
            }
            None => {
                let _ = writeln!(
                    md,
                    "| {} | {} | {} | {}/{} | | | | | | | | {} | `{}` |",
                    j.variant,
                    j.seed,
                    j.state.name(),
                    j.epochs_done,
                    j.epochs,
                    j.attempts,
                    j.id
                );
            }
        }
    }
    table_i(&mut md, sweep, &st);
    after_steps(&mut md, &st);
    let pics = sweep.dir.join("report");
    std::fs::create_dir_all(&pics)?;
    if sweep.spec.judge.is_some() {
        // Fig. 4's frames: a judge set missing on this machine costs only that picture.
        let demos = crate::job::load_judge_data(sweep).ok().flatten();
        crate::figures::write_figures(&mut md, sweep, &st, &pics, demos.as_ref())?;
    }
    let _ = writeln!(md, "\n## Per variant (mean ± sd over finished seeds)\n");
    let _ = writeln!(
        md,
        "| variant | seeds done | total | body | TD px to cube | TD ≤ 3 px |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|");
    for v in &spec.variants {
        let rs: Vec<_> = st
            .jobs
            .iter()
            .filter(|j| j.variant == v.name())
            .filter_map(|j| j.result.as_ref())
            .collect();
        if rs.is_empty() {
            let _ = writeln!(md, "| {} | 0 | | | | |", v.name());
            continue;
        }
        let col = |f: &dyn Fn(&crate::job::JobResult) -> f64| {
            mean_sd(&rs.iter().map(|r| f(r)).collect::<Vec<_>>())
        };
        let (t, ts) = col(&|r| r.loss.total as f64);
        let (b, bs) = col(&|r| r.loss.body as f64);
        let (d, ds) = col(&|r| r.attn.td_px_dist as f64);
        let (w, ws) = col(&|r| 100.0 * r.attn.td_within_3px as f64);
        let _ = writeln!(
            md,
            "| {} | {} | {t:.4e} ± {ts:.1e} | {b:.4e} ± {bs:.1e} | {d:.2} ± {ds:.2} | {w:.0} ± {ws:.0} % |",
            v.name(),
            rs.len()
        );
    }
    let _ = writeln!(md, "\n## Loss curves\n");
    for v in &spec.variants {
        let mut panels = Vec::new();
        for j in st.jobs.iter().filter(|j| j.variant == v.name()) {
            let rows = read_csv(&sweep.job_dir(&sweep.jobs[j.index]).join("losses.csv"))
                .unwrap_or_default();
            let curve = |f: fn(&a3rnn_train::metrics_log::EpochRow) -> f64| {
                rows.iter().map(|r| (r.epoch as f64, f(r))).collect()
            };
            panels.push(Panel {
                title: format!("seed {} total", j.seed),
                points: curve(|r| r.loss.total as f64),
                log_y: true,
            });
            panels.push(Panel {
                title: format!("seed {} body", j.seed),
                points: curve(|r| r.loss.body as f64),
                log_y: true,
            });
            panels.push(Panel {
                title: format!("seed {} TD px to cube", j.seed),
                points: curve(|r| r.attn.td_px_dist as f64),
                log_y: false,
            });
        }
        let name = format!("{}.png", v.name());
        plot_panels(&pics.join(&name), &panels, 3)?;
        let _ = writeln!(
            md,
            "### {}\n\n![{} loss curves](report/{name})\n",
            v.name(),
            v.name()
        );
    }
    a3rnn_data::fsutil::atomic_write_bytes(sweep.dir.join("report.md"), md.as_bytes())?;
    Ok(md)
}

/// The Table I section: per variant, the seeds whose attention settled (`a3 experiment
/// judge`), beside the paper's figure; per job its share and distance.
/// The steps after training (`after`): each finished job's blob fidelity and its
/// quantized controller in closed loop, with a link to its success map.
fn after_steps(md: &mut String, st: &crate::status::SweepStatus) {
    let rows: Vec<_> = st
        .jobs
        .iter()
        .filter_map(|j| j.result.as_ref().map(|r| (j, r)))
        .filter(|(_, r)| r.quantized.is_some())
        .collect();
    if rows.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "\n## After training: the quantized controller (`after = [\"quantize\", \"eval\"]`)\n\n\
         Fidelity of `model.a3b` against the f32 checkpoint on the held-out demonstrations; closed \
         loop: its fixed-point step (the firmware's) drives the simulated Panda, as `a3 eval --blob`.\n"
    );
    let _ = writeln!(
        md,
        "| variant | seed | worst joint RMSE (% range) | TD err px | min SQNR dB | trained lifted | held-out lifted | grid lifted (outside the training box) | closed-loop TD settled (share ≤ R, mean px) | map |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    for (j, r) in rows {
        let q = r.quantized.as_ref().expect("filtered on quantized");
        let (cl, map) = match &r.closed_loop {
            Some(c) => (
                format!(
                    "{}/{} | {}/{} | {} | {} ({:.0} %, {:.1} px)",
                    c.successes,
                    c.episodes,
                    c.held_out_successes,
                    c.held_out_episodes,
                    match (
                        c.grid_successes,
                        c.grid_episodes,
                        c.grid_outside_successes,
                        c.grid_outside_region,
                    ) {
                        (Some(k), Some(n), Some(ko), Some(no)) => format!("{k}/{n} ({ko}/{no})"),
                        _ => "–".to_string(),
                    },
                    if c.attention_settled { "yes" } else { "no" },
                    100.0 * c.attention_share_within,
                    c.attention_mean_nearest_px
                ),
                format!("[map](jobs/{}/{})", j.id, crate::after::MAP_FILE),
            ),
            None => ("– | – | – | –".to_string(), "–".to_string()),
        };
        let _ = writeln!(
            md,
            "| {} | {} | {:.3} | {:.3} | {:.1} | {cl} | {map} |",
            j.variant, j.seed, q.joint_rmse_pct, q.td_point_err_px, q.min_sqnr_db
        );
    }
}

/// Table I at every judged epoch: per variant, how many finished seeds' TD attention was
/// settled at that epoch (the paper judges at the end of a longer training; this shows
/// what an earlier or later cut would say).
fn over_training(md: &mut String, sweep: &Sweep, st: &crate::status::SweepStatus) {
    use crate::judge::JUDGE_HISTORY_FILE;
    let hist: Vec<(String, Vec<crate::judge::JudgeRecord>)> = st
        .jobs
        .iter()
        .filter(|j| j.result.is_some())
        .map(|j| {
            let dir = sweep.job_dir(&sweep.jobs[j.index]);
            let h = crate::job::read_judge_history(&dir.join(JUDGE_HISTORY_FILE));
            (j.variant.clone(), h)
        })
        .filter(|(_, h)| !h.is_empty())
        .collect();
    let mut epochs: Vec<u64> = hist
        .iter()
        .flat_map(|(_, h)| h.iter().map(|r| r.epoch))
        .collect();
    epochs.sort_unstable();
    epochs.dedup();
    if epochs.is_empty() {
        return;
    }
    let _ = writeln!(
        md,
        "\nSeeds settled at each judged epoch (settled / judged; epoch 0 is the untrained model):\n"
    );
    let head: Vec<String> = epochs.iter().map(|e| e.to_string()).collect();
    let _ = writeln!(md, "| variant | {} |", head.join(" | "));
    let _ = writeln!(md, "|---|{}", "---|".repeat(epochs.len()));
    for v in &sweep.spec.variants {
        let hs: Vec<_> = hist.iter().filter(|(n, _)| n == v.name()).collect();
        if hs.is_empty() {
            continue;
        }
        let cells: Vec<String> = epochs
            .iter()
            .map(|&e| {
                let at: Vec<bool> = hs
                    .iter()
                    .filter_map(|(_, h)| h.iter().find(|r| r.epoch == e).map(|r| r.settled))
                    .collect();
                format!("{}/{}", at.iter().filter(|&&x| x).count(), at.len())
            })
            .collect();
        let _ = writeln!(md, "| {} | {} |", v.name(), cells.join(" | "));
    }
}

fn table_i(md: &mut String, sweep: &Sweep, st: &crate::status::SweepStatus) {
    use crate::judge::{paper_table_i, read_judge};
    let judged: Vec<_> = st
        .jobs
        .iter()
        .filter_map(|j| read_judge(&sweep.job_dir(&sweep.jobs[j.index])).map(|r| (j, r)))
        .collect();
    let _ = writeln!(md, "\n## Table I: does TD attention settle on the cube?\n");
    if judged.is_empty() {
        let _ = writeln!(
            md,
            "No job judged yet: `a3 experiment judge DIR --data DEMOS` (README \"The attention judge\").\n"
        );
        return;
    }
    let r0 = &judged[0].1;
    let _ = writeln!(
        md,
        "Judged teacher-forced on `{}` at each job's last checkpoint: settled when ≥ {:.0} % of the \
         reach-phase ticks have a TD point within {} px of the cube (`a3 judge`).\n",
        r0.data,
        100.0 * r0.share,
        r0.radius_px
    );
    let _ = writeln!(
        md,
        "| variant | seeds settled (here) | paper (12 seeds) | epochs to settle (median over settled seeds) | quantized controller lifted, trained places (all seeds) |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|");
    for v in &sweep.spec.variants {
        let rs: Vec<_> = judged
            .iter()
            .filter(|(j, _)| j.variant == v.name())
            .collect();
        let settled = rs.iter().filter(|(_, r)| r.settled).count();
        let mut since: Vec<u64> = rs
            .iter()
            .filter_map(|(j, _)| j.result.as_ref()?.judge.as_ref()?.settled_since_epoch)
            .collect();
        since.sort_unstable();
        let lifted: Vec<_> = rs
            .iter()
            .filter_map(|(j, _)| j.result.as_ref()?.closed_loop.as_ref())
            .collect();
        let _ = writeln!(
            md,
            "| {} | {settled} of {} judged ({}) | {} | {} | {} |",
            v.name(),
            rs.len(),
            if rs.is_empty() {
                "–".to_string()
            } else {
                format!("{:.0} %", 100.0 * settled as f64 / rs.len() as f64)
            },
            paper_table_i(v.name()).unwrap_or("–"),
            since
                .get(since.len().saturating_sub(1) / 2)
                .filter(|_| !since.is_empty())
                .map_or("–".to_string(), |e| e.to_string()),
            if lifted.is_empty() {
                "–".to_string()
            } else {
                format!(
                    "{} of {} episodes",
                    lifted.iter().map(|c| c.successes).sum::<usize>(),
                    lifted.iter().map(|c| c.episodes).sum::<usize>()
                )
            }
        );
    }
    over_training(md, sweep, st);
    let _ = writeln!(
        md,
        "\n| variant | seed | epoch | settled | first settled at epoch | settled since epoch | share within {} px | mean nearest TD px | within 8 px | within 16 px |",
        r0.radius_px
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    for (j, r) in &judged {
        let at = |px: f64| {
            r.curve
                .iter()
                .find(|(x, _)| *x == px)
                .map_or(f64::NAN, |c| c.1)
        };
        // Judged while training (`[judge]`): the first epoch it settled; judged after
        // (`a3 experiment judge`): not known.
        let (first, since) = match j.result.as_ref().and_then(|r| r.judge.as_ref()) {
            Some(g) => (
                g.first_settled_epoch
                    .map_or("never".to_string(), |e| e.to_string()),
                g.settled_since_epoch
                    .map_or("–".to_string(), |e| e.to_string()),
            ),
            None => ("–".to_string(), "–".to_string()),
        };
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {first} | {since} | {:.1} % | {:.1} | {:.1} % | {:.1} % |",
            j.variant,
            j.seed,
            r.epoch,
            if r.settled { "yes" } else { "no" },
            100.0 * r.share_within,
            r.mean_nearest_px,
            100.0 * at(8.0),
            100.0 * at(16.0)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_sweep_with_nothing_done_costs_plain_zero() {
        let st = SweepStatus {
            counts: Default::default(),
            jobs: Vec::new(),
        };
        let c = cost(&st);
        assert_eq!(format!("{:.4}", c.spent_core_hours), "0.0000");
        assert_eq!((c.pending_core_hours, c.per_job_core_seconds), (None, None));
    }
}
