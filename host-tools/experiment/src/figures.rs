//! The paper's developmental analyses, drawn from a judged sweep's `judge_epochs.jsonl`:
//! Fig. 3 (each amalgamated query's cosine similarity to the BU pseudo-queries across
//! epochs: mean and spread over seeds, per head) and Fig. 4 (attention snapshots across
//! epochs for a typical and a failing seed of A³RNN and A²RNN).
use crate::job::read_judge_history;
use crate::judge::{JudgeRecord, JUDGE_HISTORY_FILE};
use crate::status::SweepStatus;
use crate::sweep::Sweep;
use a3rnn_data::dataset::Dataset;
use a3rnn_train::plot::{plot_multi, MultiPanel, Series};
use a3rnn_train::snapshot::render_frame;
use anyhow::Result;
use std::fmt::Write;
use std::path::Path;

/// File names of the pictures, under the report's folder.
pub const FIG3_FILE: &str = "fig3-query-bu-cos.png";

/// Colours of the heads' curves (cycled), as the snapshots' TD circles.
const HEAD_COLOURS: [[u8; 3]; 4] = [[0, 160, 255], [255, 0, 200], [0, 200, 60], [255, 128, 0]];

/// Most epochs (rows) in one Fig. 4 picture: the first, the last, evenly between.
pub const FIG4_ROWS: usize = 6;

/// The judged history of every finished job, by variant name, in grid order.
fn histories(sweep: &Sweep, st: &SweepStatus) -> Vec<(String, u64, Vec<JudgeRecord>)> {
    st.jobs
        .iter()
        .filter(|j| j.result.is_some())
        .map(|j| {
            let dir = sweep.job_dir(&sweep.jobs[j.index]);
            (
                j.variant.clone(),
                j.seed,
                read_judge_history(&dir.join(JUDGE_HISTORY_FILE)),
            )
        })
        .filter(|(_, _, h)| !h.is_empty())
        .collect()
}

/// Mean and sample standard deviation (0 for one value).
fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n.max(1.0);
    let var = match v.len() {
        0 | 1 => 0.0,
        _ => v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0),
    };
    (m, var.sqrt())
}

/// Per judged epoch (in order) and head, the similarities over the seeds that have it.
fn cos_by_epoch(hs: &[&Vec<JudgeRecord>]) -> Vec<(u64, Vec<Vec<f64>>)> {
    let mut epochs: Vec<u64> = hs.iter().flat_map(|h| h.iter().map(|r| r.epoch)).collect();
    epochs.sort_unstable();
    epochs.dedup();
    epochs
        .into_iter()
        .map(|e| {
            let recs: Vec<&JudgeRecord> = hs
                .iter()
                .filter_map(|h| h.iter().find(|r| r.epoch == e))
                .filter(|r| !r.query_bu_cos.is_empty())
                .collect();
            let heads = recs.iter().map(|r| r.query_bu_cos.len()).max().unwrap_or(0);
            let per_head = (0..heads)
                .map(|k| {
                    recs.iter()
                        .filter_map(|r| r.query_bu_cos.get(k).copied())
                        .collect()
                })
                .collect();
            (e, per_head)
        })
        .collect()
}

/// Append the Fig. 3 and Fig. 4 sections to `md`, drawing their pictures into `pics`
/// (`report/`); `judge_demos` are the demonstrations the jobs were judged on (their
/// frames are Fig. 4's backgrounds; `None`: the section says why it is missing).
pub fn write_figures(
    md: &mut String,
    sweep: &Sweep,
    st: &SweepStatus,
    pics: &Path,
    judge_demos: Option<&Dataset>,
) -> Result<()> {
    let hist = histories(sweep, st);
    if hist.is_empty() {
        return Ok(());
    }
    fig3(md, sweep, &hist, pics)?;
    fig4(md, &hist, pics, judge_demos)
}

fn fig3(
    md: &mut String,
    sweep: &Sweep,
    hist: &[(String, u64, Vec<JudgeRecord>)],
    pics: &Path,
) -> Result<()> {
    let _ = writeln!(
        md,
        "\n## Fig. 3 analogue: amalgamated queries' similarity to the BU pseudo-queries\n\n\
         Per head, the mean cosine similarity of the amalgamated query q_A to the BU pseudo-queries over \
         the reach-phase ticks of the judged demonstrations (teacher-forced), at every judged epoch; the \
         curves are the mean over finished seeds (thick) and mean ± sd (thin). The paper: high early, \
         falling later.\n"
    );
    let _ = writeln!(
        md,
        "| variant | seeds | heads | first judged epoch: mean ± sd | last judged epoch: mean ± sd |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|");
    let mut panels = Vec::new();
    for v in &sweep.spec.variants {
        let hs: Vec<&Vec<JudgeRecord>> = hist
            .iter()
            .filter(|(n, _, _)| n == v.name())
            .map(|(_, _, h)| h)
            .collect();
        let by_epoch = cos_by_epoch(&hs);
        let heads = by_epoch.iter().map(|(_, h)| h.len()).max().unwrap_or(0);
        if hs.is_empty() || heads == 0 {
            continue;
        }
        // Over seeds and heads together, at an epoch.
        let pooled = |k: usize| -> String {
            let all: Vec<f64> = by_epoch[k].1.iter().flatten().copied().collect();
            let (m, s) = mean_sd(&all);
            format!("{m:.3} ± {s:.3} (epoch {})", by_epoch[k].0)
        };
        let _ = writeln!(
            md,
            "| {} | {} | {heads} | {} | {} |",
            v.name(),
            hs.len(),
            pooled(0),
            pooled(by_epoch.len() - 1)
        );
        let mut series = Vec::new();
        for k in 0..heads {
            let colour = HEAD_COLOURS[k % HEAD_COLOURS.len()];
            let stats: Vec<(f64, (f64, f64))> = by_epoch
                .iter()
                .filter_map(|(e, h)| {
                    h.get(k)
                        .filter(|x| !x.is_empty())
                        .map(|x| (*e as f64, mean_sd(x)))
                })
                .collect();
            for (sign, width) in [(0.0, 2), (-1.0, 1), (1.0, 1)] {
                series.push(Series {
                    points: stats.iter().map(|(e, (m, s))| (*e, m + sign * s)).collect(),
                    colour,
                    width,
                });
            }
        }
        panels.push(MultiPanel {
            title: format!("{}: cos(q_A, q_BU) per head", v.name()),
            series,
            log_y: false,
        });
    }
    if panels.is_empty() {
        let _ = writeln!(md, "\nNo variant with BU pseudo-queries judged yet.");
        return Ok(());
    }
    plot_multi(&pics.join(FIG3_FILE), &panels, 3)?;
    let _ = writeln!(
        md,
        "\n![Fig. 3 analogue](report/{FIG3_FILE})\n\nHeads' colours as the TD circles of Fig. 4."
    );
    Ok(())
}

/// The rows of a Fig. 4 picture: at most [`FIG4_ROWS`] of `n` judged epochs, evenly
/// spaced, the first and the last always in.
pub fn fig4_rows(n: usize) -> Vec<usize> {
    if n <= FIG4_ROWS {
        return (0..n).collect();
    }
    let mut rows: Vec<usize> = (0..FIG4_ROWS)
        .map(|k| k * (n - 1) / (FIG4_ROWS - 1))
        .collect();
    rows.dedup();
    rows
}

fn fig4(
    md: &mut String,
    hist: &[(String, u64, Vec<JudgeRecord>)],
    pics: &Path,
    judge_demos: Option<&Dataset>,
) -> Result<()> {
    let _ = writeln!(
        md,
        "\n## Fig. 4 analogue: attention across epochs\n\n\
         One judged demonstration (episode 0 of the judge set, teacher-forced): rows are judged epochs \
         (top: the untrained model), columns the ticks of its start, mid-reach, grasp and mid-lift. TD \
         points are coloured circles (one colour per head), BU points yellow dots, the cube's \
         ground-truth pixel a black cross. Per variant, the *typical* seed is the one with the median \
         mean-nearest-TD distance at the last judged epoch, the *failing* seed the one with the largest.\n"
    );
    let Some(demos) = judge_demos else {
        let _ = writeln!(
            md,
            "Not drawn: the judge's demonstrations are not readable here (README \"Sweeps\": \
             re-collect them)."
        );
        return Ok(());
    };
    for name in ["a3rnn", "a2rnn"] {
        let mut jobs: Vec<&(String, u64, Vec<JudgeRecord>)> =
            hist.iter().filter(|(n, _, _)| n == name).collect();
        if jobs.is_empty() {
            continue;
        }
        let last_px = |h: &Vec<JudgeRecord>| h.last().map_or(f64::INFINITY, |r| r.mean_nearest_px);
        jobs.sort_by(|a, b| last_px(&a.2).total_cmp(&last_px(&b.2)));
        let typical = jobs[(jobs.len() - 1) / 2];
        let failing = jobs[jobs.len() - 1];
        let mut picks = vec![("typical", typical)];
        if failing.1 != typical.1 {
            picks.push(("failing", failing));
        }
        for (role, (_, seed, h)) in picks {
            let file = format!("fig4-{name}-s{seed}.png");
            let epochs = draw_fig4(&pics.join(&file), h, demos)?;
            let last = h.last().expect("histories are not empty");
            let _ = writeln!(
                md,
                "### {name}, seed {seed} ({role}: {:.1} px, {} at epoch {})\n\nRows: epochs {}.\n\n\
                 ![{name} seed {seed} attention across epochs](report/{file})\n",
                last.mean_nearest_px,
                if last.settled { "settled" } else { "not settled" },
                last.epoch,
                epochs
                    .iter()
                    .map(|e| e.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    Ok(())
}

/// Draw one seed's Fig. 4 grid into `path`; the epochs of its rows.
fn draw_fig4(path: &Path, h: &[JudgeRecord], demos: &Dataset) -> Result<Vec<u64>> {
    let recs: Vec<&JudgeRecord> = h.iter().filter(|r| r.snapshot.is_some()).collect();
    let rows: Vec<&JudgeRecord> = fig4_rows(recs.len()).into_iter().map(|k| recs[k]).collect();
    anyhow::ensure!(!rows.is_empty(), "no snapshot recorded");
    let cols = rows
        .iter()
        .map(|r| r.snapshot.as_ref().map_or(0, |s| s.ticks.len()))
        .max()
        .unwrap_or(0)
        .max(1);
    let mut cells = Vec::new();
    for r in &rows {
        let snap = r.snapshot.as_ref().expect("filtered on snapshots");
        let e = demos
            .episodes
            .get(snap.episode)
            .ok_or_else(|| anyhow::anyhow!("the judge set has no episode {}", snap.episode))?;
        let fb = e.images.len() / e.len().max(1);
        for t in &snap.ticks {
            let frame = e
                .images
                .get(t.tick * fb..(t.tick + 1) * fb)
                .ok_or_else(|| {
                    anyhow::anyhow!("episode {} has no tick {}", snap.episode, t.tick)
                })?;
            cells.push(Some(render_frame(
                frame,
                &[],
                0,
                &t.td_points,
                &t.bu_points,
                t.cube_px,
            )));
        }
        cells.extend((snap.ticks.len()..cols).map(|_| None));
    }
    let side = cells.iter().flatten().map(|c| c.width()).max().unwrap_or(1);
    // A white gap between cells.
    let pitch = side + 4;
    let mut img = image::RgbImage::from_pixel(
        pitch * cols as u32,
        pitch * rows.len() as u32,
        image::Rgb([255, 255, 255]),
    );
    for (k, c) in cells.iter().enumerate() {
        if let Some(c) = c {
            let (x, y) = ((k % cols) as u32 * pitch, (k / cols) as u32 * pitch);
            image::imageops::replace(&mut img, c, i64::from(x), i64::from(y));
        }
    }
    a3rnn_data::fsutil::atomic_write_bytes(path, &a3rnn_train::plot::png_bytes(&img)?)?;
    Ok(rows.iter().map(|r| r.epoch).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fig4_rows_keep_the_first_and_last_epoch_and_at_most_six() {
        assert_eq!(fig4_rows(0), Vec::<usize>::new());
        assert_eq!(fig4_rows(3), [0, 1, 2]);
        assert_eq!(fig4_rows(11), [0, 2, 4, 6, 8, 10]);
        let r = fig4_rows(101);
        assert_eq!((r.len(), r[0], *r.last().unwrap()), (6, 0, 100));
    }

    #[test]
    fn cos_by_epoch_pools_seeds_per_head_and_skips_models_without_bu() {
        let rec = |epoch, cos: Vec<f64>| JudgeRecord {
            data: "d".into(),
            epoch,
            settled: false,
            share_within: 0.0,
            mean_nearest_px: 1.0,
            radius_px: 4.0,
            share: 0.5,
            curve: vec![],
            query_bu_cos: cos,
            snapshot: None,
        };
        let a = vec![rec(0, vec![0.1, 0.2]), rec(10, vec![0.3, 0.4])];
        let b = vec![rec(0, vec![0.5, 0.6]), rec(10, vec![])];
        let by = cos_by_epoch(&[&a, &b]);
        assert_eq!(by.len(), 2);
        assert_eq!(by[0], (0, vec![vec![0.1, 0.5], vec![0.2, 0.6]]));
        // Seed b reported no similarity at epoch 10: only a counts there.
        assert_eq!(by[1], (10, vec![vec![0.3], vec![0.4]]));
        let (m, s) = mean_sd(&by[0].1[0]);
        assert!((m - 0.3).abs() < 1e-12 && (s - 0.08f64.sqrt()).abs() < 1e-12);
    }
}
