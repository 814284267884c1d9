//! Table I's judge: does a model's top-down attention settle on the task object?
//! (The pure rule over traces; the teacher-forced traces of the f32 model are
//! `a3rnn_train::judge`'s, the closed-loop ones [`crate::control::run_episode`]'s.)
//!
//! The rule, fixed before the sweeps it judges were looked at (README "The attention
//! judge" says why each number):
//! - **Where**: on demonstration sequences the model was not trained on (a second
//!   `a3 collect` with another seed), teacher-forced: the model steps through each
//!   recorded episode with the recorded frames and joints, its recurrent state carried.
//! - **When**: the *reach phase* of each episode, its ticks before the demonstrated
//!   gripper command first closes (the arm moves to the cube; after the grasp the cube
//!   moves with the hand, and any point on the hand is also near the cube).
//! - **On the object**: a tick counts when at least one TD point is within
//!   [`JudgeRule::radius_px`] = 4 image px of the cube's ground-truth pixel. The cube
//!   covers about 4 × 6 px of the 64 × 64 frame (half-extents 2–3 px, measured on an
//!   `a3 collect --frames` picture) and TD points live on a 32 × 32 grid (2 px cells), so
//!   4 px is "on the cube or the cell next to its edge".
//! - **Settled**: at least [`JudgeRule::share`] = 50 % of all reach-phase ticks count
//!   (over every judged episode together): attention that only passes over the cube, or
//!   sits on it for one place of three, does not.
//! - **Which checkpoint**: the last one of the run (the epoch count the sweep names).
//!
//! Beside the verdict, [`Verdict::curve`] is the share of reach-phase ticks within R px
//! for R = 1 … 16, so a reader can apply another threshold.
use a3rnn_runtime::coords::feat_to_image_px;
use serde::Serialize;

/// Distance in image pixels from an attention point (`[0,1]²` map coordinates) to a
/// pixel such as the cube's: the one distance the judge and the training metrics use.
pub fn point_px_dist(p: [f32; 2], px: [f32; 2]) -> f64 {
    let (x, y) = (feat_to_image_px(p[0]), feat_to_image_px(p[1]));
    (((x - px[0]).powi(2) + (y - px[1]).powi(2)) as f64).sqrt()
}

/// The thresholds of the judge (the defaults are the rule in the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct JudgeRule {
    /// A tick counts when the nearest TD point is within this many image pixels.
    pub radius_px: f64,
    /// A run is settled when at least this share of reach-phase ticks count.
    pub share: f64,
}

impl Default for JudgeRule {
    fn default() -> Self {
        JudgeRule {
            radius_px: 4.0,
            share: 0.5,
        }
    }
}

/// The radii of [`Verdict::curve`], image pixels.
pub const CURVE_RADII: [f64; 16] = [
    1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0, 16.0,
];

/// One episode's attention as the judge reads it: per tick, the nearest TD point's
/// distance to the cube pixel; and where the reach phase ends.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Trace {
    /// Per tick, image pixels from the nearest TD point to the cube's pixel.
    pub nearest_px: Vec<f64>,
    /// Ticks `0..reach_end` are the reach phase.
    pub reach_end: usize,
}

impl Trace {
    /// The trace of per-tick TD points (`[0, 1]²` map coordinates) against per-tick cube
    /// pixels, with the reach phase ending at `reach_end` (clamped to the length).
    pub fn of_points(td: &[Vec<[f32; 2]>], cube_px: &[[f32; 2]], reach_end: usize) -> Trace {
        let nearest_px: Vec<f64> = td
            .iter()
            .zip(cube_px)
            .map(|(pts, &c)| {
                pts.iter()
                    .map(|&p| point_px_dist(p, c))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let reach_end = reach_end.min(nearest_px.len());
        Trace {
            nearest_px,
            reach_end,
        }
    }
}

/// The judge's finding over a set of traces.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Verdict {
    /// The rule applied.
    pub rule: JudgeRule,
    /// Whether the attention settled on the object (share ≥ `rule.share`).
    pub settled: bool,
    /// Share of reach-phase ticks with a TD point within `rule.radius_px`.
    pub share_within: f64,
    /// Mean nearest-TD-point distance over the reach phase, image pixels.
    pub mean_nearest_px: f64,
    /// Reach-phase ticks judged (all episodes).
    pub ticks: usize,
    /// Episodes judged.
    pub episodes: usize,
    /// `(R, share of reach-phase ticks within R px)` for every R of [`CURVE_RADII`].
    pub curve: Vec<(f64, f64)>,
}

/// Judge `traces` by `rule`. With no reach-phase tick at all the verdict is "not settled"
/// with a share of 0 (nothing showed the attention on the object).
pub fn judge(traces: &[Trace], rule: JudgeRule) -> Verdict {
    let reach: Vec<f64> = traces
        .iter()
        .flat_map(|t| t.nearest_px[..t.reach_end].iter().copied())
        .collect();
    let n = reach.len();
    let share = |r: f64| {
        if n == 0 {
            0.0
        } else {
            reach.iter().filter(|&&d| d <= r).count() as f64 / n as f64
        }
    };
    let share_within = share(rule.radius_px);
    Verdict {
        rule,
        settled: n > 0 && share_within >= rule.share,
        share_within,
        mean_nearest_px: if n == 0 {
            f64::NAN
        } else {
            reach.iter().sum::<f64>() / n as f64
        },
        ticks: n,
        episodes: traces.len(),
        curve: CURVE_RADII.iter().map(|&r| (r, share(r))).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use a3rnn_runtime::coords::image_px_to_feat;

    /// A trace whose TD points follow `at(t)` (image px) while the cube is at (20, 30).
    fn trace(ticks: usize, reach: usize, at: impl Fn(usize) -> [f32; 2]) -> Trace {
        let cube = vec![[20.0f32, 30.0]; ticks];
        let td: Vec<Vec<[f32; 2]>> = (0..ticks)
            .map(|t| {
                let [x, y] = at(t);
                // A far second point: the judge takes the nearest.
                vec![[image_px_to_feat(x), image_px_to_feat(y)], [0.0, 0.0]]
            })
            .collect();
        Trace::of_points(&td, &cube, reach)
    }

    #[test]
    fn attention_on_the_object_settles() {
        let t = trace(120, 80, |t| [20.0 + (t % 3) as f32, 30.0 - 1.0]);
        let v = judge(&[t], JudgeRule::default());
        assert!(v.settled, "{v:?}");
        assert_eq!(v.share_within, 1.0);
        assert_eq!(v.ticks, 80);
        assert!(v.mean_nearest_px < 3.0);
    }

    #[test]
    fn attention_at_a_corner_does_not_settle() {
        // The "dark room": TD parked in the image corner.
        let t = trace(120, 80, |_| [0.5, 0.5]);
        let v = judge(&[t], JudgeRule::default());
        assert!(!v.settled);
        assert_eq!(v.share_within, 0.0);
        assert!(v.mean_nearest_px > 30.0);
        // Even the widest radius of the curve does not reach it.
        assert_eq!(v.curve.last().unwrap().1, 0.0);
    }

    #[test]
    fn attention_that_only_passes_over_the_object_does_not_settle() {
        // Wandering across the image, on the cube for 10 of 80 reach ticks.
        let t = trace(120, 80, |t| {
            if (30..40).contains(&t) {
                [20.0, 30.0]
            } else {
                [(t % 64) as f32, 60.0]
            }
        });
        let v = judge(&[t], JudgeRule::default());
        assert!(!v.settled, "{v:?}");
        assert!((v.share_within - 10.0 / 80.0).abs() < 1e-9);
    }

    #[test]
    fn only_the_reach_phase_counts_and_the_curve_grows_with_the_radius() {
        // Off the cube (6 px) while reaching, on it after the grasp: not settled.
        let t = trace(
            100,
            50,
            |t| if t < 50 { [26.0, 30.0] } else { [20.0, 30.0] },
        );
        let v = judge(std::slice::from_ref(&t), JudgeRule::default());
        assert!(!v.settled);
        assert_eq!(v.share_within, 0.0);
        // The curve: nothing within 5 px, everything within 6 px.
        assert_eq!(v.curve[4], (5.0, 0.0));
        assert_eq!(v.curve[5], (6.0, 1.0));
        assert!(v.curve.windows(2).all(|w| w[0].1 <= w[1].1));
        // Another threshold is the reader's to apply: R = 6 px settles it.
        let wide = JudgeRule {
            radius_px: 6.0,
            ..JudgeRule::default()
        };
        assert!(judge(&[t], wide).settled);
    }

    #[test]
    fn the_share_is_over_all_episodes_together_and_nothing_judged_is_not_settled() {
        let on = trace(60, 40, |_| [20.0, 30.0]);
        let off = trace(60, 40, |_| [60.0, 5.0]);
        let v = judge(&[on.clone(), off.clone(), off], JudgeRule::default());
        assert!(!v.settled);
        assert!((v.share_within - 1.0 / 3.0).abs() < 1e-9);
        assert_eq!(v.episodes, 3);
        let none = judge(&[], JudgeRule::default());
        assert!(!none.settled && none.ticks == 0);
        let v = judge(&[on.clone(), on], JudgeRule::default());
        assert!(v.settled);
    }
}
