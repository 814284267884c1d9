//! From a source episode's control steps to the dataset's ticks, by time.
//!
//! A source episode is a sequence of simulator states, one per control step of its
//! recording (robosuite stores `sim.get_state().flatten()`, whose first number is the
//! simulation time). The dataset's tick is `a3 collect`'s (`STEPS_PER_TICK` control steps
//! of the plant, 0.1 s), so that a policy trained on it runs at the rate it was trained at.
//! The source's control period comes from the state times; it must divide the tick
//! (20 Hz robosuite and robomimic data: 2 states per tick, 10 Hz: 1, 40 Hz: 4), and tick
//! `k` takes the state recorded at `k · tick` after the first: no state is interpolated,
//! since a blend of two contact states is not a state the simulator passed through.
//!
//! The trainer batches whole sequences of one length, so every episode becomes exactly
//! `ticks` ticks (by default the 120 of `a3 collect`'s demonstrations). An episode with
//! more is refused (raise `--ticks`), not cut: its end is the lift the policy must learn.
//! One with fewer is refused as too short for the tick unless `pad_end` holds its last
//! state for the remaining ticks (the arm at rest where the demonstration ended).
use anyhow::{bail, ensure};

/// How far apart (seconds) two state times may be from one control period and still
/// count as evenly spaced: MuJoCo adds its timestep in f64, so a 0.05 s period drifts
/// by ~1e-15 s; a dropped or repeated state is off by a whole period.
pub const TIME_SLACK_S: f64 = 1e-6;

/// Which source state each tick takes.
#[derive(Clone, Debug, PartialEq)]
pub struct TickPlan {
    /// Source state index of each tick, `ticks` of them.
    pub index: Vec<usize>,
    /// Source states per tick.
    pub stride: usize,
    /// The source's control period, seconds.
    pub period_s: f64,
    /// Ticks the source's states cover (before padding).
    pub covered: usize,
}

impl TickPlan {
    /// Ticks that repeat the last covered state (`pad_end`).
    pub fn padded(&self) -> usize {
        self.index.len() - self.covered
    }
}

/// The plan for an episode of states at `times` (seconds, one per state): `ticks` ticks
/// of `tick_s` seconds. `name` names the episode in every refusal.
pub fn plan(
    name: &str,
    times: &[f64],
    tick_s: f64,
    ticks: usize,
    pad_end: bool,
) -> anyhow::Result<TickPlan> {
    ensure!(
        ticks >= 2,
        "--ticks {ticks}: an episode needs at least 2 ticks"
    );
    ensure!(
        times.len() >= 2,
        "episode {name}: {} state(s); its control period cannot be told from fewer than 2",
        times.len()
    );
    if let Some(i) = times.iter().position(|t| !t.is_finite()) {
        bail!("episode {name}: the time of state {i} is {}", times[i]);
    }
    let period = times[1] - times[0];
    ensure!(
        period > TIME_SLACK_S,
        "episode {name}: states 0 and 1 are {period} s apart; state times must increase"
    );
    for (i, w) in times.windows(2).enumerate() {
        let d = w[1] - w[0];
        ensure!(
            (d - period).abs() <= TIME_SLACK_S,
            "episode {name}: states {i} and {} are {d:.6} s apart, the first two {period:.6} s: \
             the states are not one per control step (a state dropped or repeated?)",
            i + 1
        );
    }
    let per_tick = tick_s / period;
    let stride = per_tick.round() as usize;
    ensure!(
        stride >= 1 && (per_tick - stride as f64).abs() * period <= TIME_SLACK_S,
        "episode {name}: its control period {period:.6} s ({:.2} Hz) does not divide the \
         dataset's {tick_s} s tick; only sources at a whole multiple of {:.1} Hz can be \
         resampled without blending states",
        1.0 / period,
        1.0 / tick_s
    );
    let covered = (times.len() - 1) / stride + 1;
    let secs = |n: usize| n as f64 * tick_s;
    ensure!(
        covered <= ticks,
        "episode {name}: {} states at {:.1} Hz last {:.2} s = {covered} ticks of {tick_s} s, \
         more than --ticks {ticks} ({:.1} s); raise --ticks (every episode of a dataset has \
         the same length)",
        times.len(),
        1.0 / period,
        secs(covered),
        secs(ticks)
    );
    ensure!(
        covered == ticks || pad_end,
        "episode {name} is too short for the tick: {} states at {:.1} Hz give {covered} ticks \
         of {tick_s} s, --ticks {ticks} needs {:.1} s; lower --ticks, or pass --pad-end to hold \
         its last state for the remaining {} ticks",
        times.len(),
        1.0 / period,
        secs(ticks),
        ticks - covered
    );
    let last = (covered - 1) * stride;
    let index = (0..ticks).map(|k| (k * stride).min(last)).collect();
    Ok(TickPlan {
        index,
        stride,
        period_s: period,
        covered,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn times(n: usize, period: f64) -> Vec<f64> {
        // Accumulated as MuJoCo does (timestep by timestep), not multiplied.
        let mut t = 0.0f64;
        let mut v = Vec::with_capacity(n);
        for _ in 0..n {
            v.push(t);
            for _ in 0..25 {
                t += period / 25.0;
            }
        }
        v
    }

    #[test]
    fn a_20_hz_episode_of_240_states_takes_every_second_state_for_120_ticks() {
        let p = plan("demo_1", &times(240, 0.05), 0.1, 120, false).unwrap();
        assert_eq!((p.stride, p.covered, p.padded()), (2, 120, 0));
        assert_eq!(p.index[..3], [0, 2, 4]);
        assert_eq!(p.index[119], 238);
        assert!((p.period_s - 0.05).abs() < 1e-9);
        // 10 Hz: every state; 40 Hz: every fourth.
        assert_eq!(
            plan("d", &times(120, 0.1), 0.1, 120, false).unwrap().stride,
            1
        );
        assert_eq!(
            plan("d", &times(477, 0.025), 0.1, 120, false)
                .unwrap()
                .stride,
            4
        );
    }

    #[test]
    fn a_short_episode_is_refused_by_name_or_held_at_its_end() {
        let err = plan("demo_3", &times(49, 0.05), 0.1, 120, false)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("demo_3") && err.contains("too short for the tick"),
            "{err}"
        );
        assert!(
            err.contains("25 ticks") && err.contains("--pad-end"),
            "{err}"
        );
        let p = plan("demo_3", &times(49, 0.05), 0.1, 30, true).unwrap();
        assert_eq!((p.covered, p.padded()), (25, 5));
        assert_eq!(p.index[24..], [48, 48, 48, 48, 48, 48]);
    }

    #[test]
    fn a_long_episode_is_refused_not_cut() {
        let err = plan("demo_2", &times(300, 0.05), 0.1, 120, true)
            .unwrap_err()
            .to_string();
        assert!(err.contains("demo_2") && err.contains("150 ticks"), "{err}");
        assert!(err.contains("raise --ticks"), "{err}");
    }

    #[test]
    fn uneven_or_indivisible_periods_and_bad_times_are_refused() {
        let mut t = times(240, 0.05);
        t.remove(100);
        let err = plan("demo_1", &t, 0.1, 120, true).unwrap_err().to_string();
        assert!(
            err.contains("states 99 and 100") && err.contains("dropped"),
            "{err}"
        );
        let err = plan("demo_1", &times(200, 0.03), 0.1, 120, true)
            .unwrap_err()
            .to_string();
        assert!(err.contains("does not divide"), "{err}");
        let mut t = times(240, 0.05);
        t[5] = f64::NAN;
        let err = plan("demo_1", &t, 0.1, 120, true).unwrap_err().to_string();
        assert!(err.contains("time of state 5"), "{err}");
        let err = plan("demo_1", &[0.0], 0.1, 120, true)
            .unwrap_err()
            .to_string();
        assert!(err.contains("fewer than 2"), "{err}");
        let err = plan("demo_1", &[0.0, 0.0, 0.0], 0.1, 120, true)
            .unwrap_err()
            .to_string();
        assert!(err.contains("must increase"), "{err}");
    }
}
