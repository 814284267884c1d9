//! Closed-loop evaluation: which episodes run (trained places, then held-out places between
//! them), running them with any [`Policy`], and the success counts. What `a3 eval` and
//! `a3 verify` share.
use crate::control::{run_episode, Approach, ClosedLoopPlant, Policy};
use crate::judge::{judge, JudgeRule, Trace, Verdict};
use anyhow::{ensure, Context, Result};
use serde::Serialize;

/// Held-out places: the midpoints between neighbouring trained places, with the
/// places ordered along their axis of largest spread (a line across the table).
pub fn held_out_places(trained: &[[f32; 2]]) -> Vec<[f32; 2]> {
    let mut p = trained.to_vec();
    let spread = |k: usize| {
        let (lo, hi) = p
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), v| {
                (l.min(v[k]), h.max(v[k]))
            });
        hi - lo
    };
    let axis = usize::from(spread(1) >= spread(0));
    p.sort_by(|a, b| a[axis].total_cmp(&b[axis]));
    p.windows(2)
        .map(|w| [(w[0][0] + w[1][0]) / 2.0, (w[0][1] + w[1][1]) / 2.0])
        .collect()
}

/// One closed-loop episode's result.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EpisodeResult {
    /// Cube place (x, y), metres.
    pub cube_xy: [f32; 2],
    /// Whether the place is held out (not in the training set).
    pub held_out: bool,
    /// Whether the place lies inside the training region: the box the trained places
    /// span, widened by the demonstrations' ±5 mm variation.
    pub in_training_region: bool,
    /// Plant reset seed.
    pub seed: u64,
    /// First tick at which the success flag was up.
    pub lifted_at: Option<usize>,
    /// Why it failed, or how close it came: see [`Approach`].
    #[serde(flatten)]
    pub approach: Approach,
    /// Its TD attention against the cube, tick by tick (in the report as the judge's
    /// verdict over all episodes, not per tick).
    #[serde(skip)]
    pub attention: Trace,
}

/// The report of `a3 eval`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalReport {
    /// Episodes at trained places.
    pub episodes: usize,
    /// Of those, lifted.
    pub successes: usize,
    /// `successes / episodes`.
    pub success_rate: f64,
    /// Episodes at held-out places.
    pub held_out_episodes: usize,
    /// Of those, lifted.
    pub held_out_successes: usize,
    /// `held_out_successes / held_out_episodes`.
    pub held_out_success_rate: f64,
    /// Every episode.
    pub per_episode: Vec<EpisodeResult>,
    /// Table I's judge in closed loop, over every episode's reach phase (until the
    /// policy closes the gripper): does the TD attention settle on the cube?
    pub attention: Verdict,
}

fn rate(k: usize, n: usize) -> f64 {
    if n == 0 {
        0.0
    } else {
        k as f64 / n as f64
    }
}

/// The episodes `a3 eval` (and `a3 verify`) run: `episodes` at the trained
/// places (cycled), then `held_out` at the held-out places; (place, held out).
pub fn episode_plan(
    trained: &[[f32; 2]],
    episodes: usize,
    held_out: usize,
) -> Result<Vec<([f32; 2], bool)>> {
    ensure!(
        !trained.is_empty(),
        "the checkpoint names no training cube places"
    );
    let held = held_out_places(trained);
    ensure!(
        held_out == 0 || !held.is_empty(),
        "one trained place has no place between neighbours to hold out; pass --held-out-episodes 0"
    );
    Ok((0..episodes)
        .map(|k| (trained[k % trained.len()], false))
        .chain((0..held_out).map(|k| (held[k % held.len().max(1)], true)))
        .collect())
}

/// Success counts over the episodes that ran.
pub fn summarize(per_episode: Vec<EpisodeResult>) -> EvalReport {
    let traces: Vec<Trace> = per_episode.iter().map(|r| r.attention.clone()).collect();
    let count = |h: bool| {
        let e: Vec<_> = per_episode.iter().filter(|r| r.held_out == h).collect();
        (e.len(), e.iter().filter(|r| r.lifted_at.is_some()).count())
    };
    let (episodes, successes) = count(false);
    let (held_out_episodes, held_out_successes) = count(true);
    EvalReport {
        episodes,
        successes,
        success_rate: rate(successes, episodes),
        held_out_episodes,
        held_out_successes,
        held_out_success_rate: rate(held_out_successes, held_out_episodes),
        per_episode,
        attention: judge(&traces, JudgeRule::default()),
    }
}

/// Which episodes to run and how: what `a3 eval` and `a3 verify` share.
#[derive(Clone, Debug, PartialEq)]
pub struct Episodes {
    /// Episodes at the trained cube places (cycled through the places).
    pub episodes: usize,
    /// Episodes at held-out places between the trained ones.
    pub held_out_episodes: usize,
    /// Ticks per episode.
    pub ticks: usize,
    /// Control steps the plant holds each command.
    pub repeat: u16,
    /// First plant reset seed (episode k uses seed + k).
    pub seed: u64,
    /// Explicit cube places (one episode each), instead of the trained and held-out
    /// places; empty: those.
    pub places: Vec<[f32; 2]>,
}

/// How far the demonstrations place the cube from its nominal place (`a3 collect`).
pub const PLACE_JITTER_M: f32 = 0.005;

/// Whether `p` lies in the box `trained` spans, widened by [`PLACE_JITTER_M`].
pub fn in_training_region(trained: &[[f32; 2]], p: [f32; 2]) -> bool {
    (0..2).all(|k| {
        let lo = trained.iter().map(|t| t[k]).fold(f32::INFINITY, f32::min);
        let hi = trained
            .iter()
            .map(|t| t[k])
            .fold(f32::NEG_INFINITY, f32::max);
        p[k] >= lo - PLACE_JITTER_M && p[k] <= hi + PLACE_JITTER_M
    })
}

impl Episodes {
    /// The plan over `trained` places: (place, held out) per episode.
    /// Refused when episode k's reset seed, `seed + k`, would wrap.
    pub fn plan(&self, trained: &[[f32; 2]]) -> Result<Vec<([f32; 2], bool)>> {
        if !self.places.is_empty() {
            for (k, &p) in self.places.iter().enumerate() {
                crate::plant::check_place(&format!("place {k}"), p)?;
            }
            ensure!(
                self.seed.checked_add(self.places.len() as u64).is_some(),
                "--seed {}: episode k resets with seed + k, so with {} places it must be at most {}",
                self.seed,
                self.places.len(),
                u64::MAX - self.places.len() as u64
            );
            return Ok(self
                .places
                .iter()
                .map(|&p| (p, !trained.contains(&p)))
                .collect());
        }
        let n = self.episodes as u64 + self.held_out_episodes as u64;
        ensure!(
            self.seed.checked_add(n).is_some(),
            "--seed {}: episode k resets with seed + k, so with {n} episodes it must be at most {}",
            self.seed,
            u64::MAX - n
        );
        episode_plan(trained, self.episodes, self.held_out_episodes)
    }
}

/// Run the trained-place episodes, then the held-out ones.
pub fn evaluate<Po: Policy + ?Sized, P: ClosedLoopPlant>(
    policy: &mut Po,
    trained: &[[f32; 2]],
    plant: &mut P,
    args: &Episodes,
    mut on_episode: impl FnMut(&EpisodeResult),
) -> Result<EvalReport> {
    let plan = args.plan(trained)?;
    let region = |p: [f32; 2]| in_training_region(trained, p);
    let mut per_episode = Vec::new();
    for (k, (cube_xy, held_out)) in plan.into_iter().enumerate() {
        let seed = args.seed + k as u64;
        let outcome = run_episode(policy, plant, cube_xy, seed, args.ticks, args.repeat)
            .with_context(|| format!("episode {k} (cube at {cube_xy:?})"))?;
        let r = EpisodeResult {
            cube_xy,
            held_out,
            in_training_region: region(cube_xy),
            seed,
            lifted_at: outcome.lifted_at,
            approach: outcome.approach,
            attention: outcome.attention,
        };
        on_episode(&r);
        per_episode.push(r);
    }
    Ok(summarize(per_episode))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Gripper;

    #[test]
    fn gripper_thresholds_the_command_implied_by_the_smoothed_prediction() {
        let mut g = Gripper::default();
        // From s = 0, a predicted 0.3 implies a command of 0.6: dead band, stays open.
        assert_eq!(g.command(0.3), 0.0);
        assert_eq!(g.input(), 0.0);
        // The data's first step after a close is 0.5: implies 1.0, closes.
        assert_eq!(g.command(0.5), 1.0);
        assert_eq!(g.input(), 0.5);
        // From s = 0.5, predicting 0.5 implies 0.5: dead band, holds closed.
        assert_eq!(g.command(0.5), 1.0, "holds closed in the dead band");
        assert_eq!(g.input(), 0.75);
        // From s = 0.75, predicting 0.55 implies 0.35: still holds; 0.45 implies 0.15: opens.
        assert_eq!(g.command(0.55), 1.0);
        assert_eq!(g.command(0.45), 0.0);
    }

    #[test]
    fn a_seed_that_would_wrap_is_refused_before_any_episode() {
        let mut e = Episodes {
            episodes: 2,
            held_out_episodes: 1,
            ticks: 10,
            repeat: 5,
            seed: u64::MAX - 3,
            places: Vec::new(),
        };
        assert_eq!(e.plan(&[[0.0, 0.0], [0.0, 0.1]]).unwrap().len(), 3);
        e.seed = u64::MAX - 2;
        let err = e.plan(&[[0.0, 0.0], [0.0, 0.1]]).unwrap_err().to_string();
        assert!(err.contains("--seed") && err.contains("at most"), "{err}");
    }

    #[test]
    fn explicit_places_are_planned_once_each_and_off_table_ones_refused() {
        let trained = [[0.0, -0.1], [0.0, 0.0], [0.0, 0.1]];
        let mut e = Episodes {
            episodes: 3,
            held_out_episodes: 2,
            ticks: 10,
            repeat: 5,
            seed: 7,
            places: vec![[0.0, 0.0], [0.05, 0.02], [0.0, 0.104]],
        };
        let plan = e.plan(&trained).unwrap();
        assert_eq!(
            plan,
            vec![
                ([0.0, 0.0], false),
                ([0.05, 0.02], true),
                ([0.0, 0.104], true)
            ]
        );
        assert!(in_training_region(&trained, [0.0, 0.104]));
        assert!(
            !in_training_region(&trained, [0.05, 0.02]),
            "off the line of places"
        );
        assert!(!in_training_region(&trained, [0.0, 0.2]));
        e.places.push([0.31, 0.0]);
        let err = e.plan(&trained).unwrap_err().to_string();
        assert!(err.contains("place 3") && err.contains("±0.3 m"), "{err}");
        e.places = vec![[f32::NAN, 0.0]];
        assert!(e.plan(&trained).is_err());
    }

    #[test]
    fn held_out_places_are_midpoints_along_the_line() {
        let h = held_out_places(&[[0.0, 0.1], [0.0, -0.1], [0.0, 0.0]]);
        assert_eq!(h, vec![[0.0, -0.05], [0.0, 0.05]]);
        assert!(held_out_places(&[[0.0, 0.0]]).is_empty());
    }
}
