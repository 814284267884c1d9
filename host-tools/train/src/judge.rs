//! Teacher-forced traces of the f32 model for Table I's judge; the rule itself (and
//! why each number) is [`a3rnn_loop::judge`]'s, re-exported here.
use crate::api::{ParamStore, TickView, Trainable};
use a3rnn_data::dataset::Episode;
pub use a3rnn_loop::judge::*;
use a3rnn_runtime::config::{cap, JointBounds};

/// The reach phase of a demonstration: its ticks before the gripper command first closes
/// (the whole episode if it never does).
pub fn reach_end(e: &Episode) -> usize {
    e.targets
        .iter()
        .position(|t| t[cap::JOINTS - 1] > 0.5)
        .unwrap_or(e.len())
}

/// Each tick's view of `model` teacher-forced on `e`: the recorded frames and joints in
/// tick order, the recurrent state carried from a zero start (Fig. 3/4 read the queries'
/// similarity and the points from it).
pub fn teacher_forced_views<M: Trainable>(
    model: &M,
    params: &ParamStore,
    bounds: &JointBounds,
    e: &Episode,
) -> Vec<TickView> {
    let mut state = model.zero_state();
    // The episode's own frame size (the tests' synthetic sets are 16 px, not 64).
    let fb = (e.images.len() / e.len().max(1)).max(1);
    e.images
        .chunks_exact(fb)
        .zip(&e.joints)
        .map(|(frame, j)| model.step(params, &mut state, frame, &bounds.normalize(j)))
        .collect()
}

/// The judge's trace of `views` (from [`teacher_forced_views`] on `e`): the TD points of
/// every tick against the recorded cube pixel.
pub fn trace_of_views(views: &[TickView], e: &Episode) -> Trace {
    let td: Vec<Vec<[f32; 2]>> = views.iter().map(|v| v.td_points.clone()).collect();
    Trace::of_points(&td, &e.cube_px, reach_end(e))
}

/// The teacher-forced trace of `model` on `e` ([`teacher_forced_views`] judged).
pub fn teacher_forced_trace<M: Trainable>(
    model: &M,
    params: &ParamStore,
    bounds: &JointBounds,
    e: &Episode,
) -> Trace {
    trace_of_views(&teacher_forced_views(model, params, bounds, e), e)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_teacher_forced_trace_has_a_distance_per_tick_and_ends_reach_at_the_grasp() {
        use crate::model::{synthetic_episodes, tiny_config, A3Model};
        use a3rnn_runtime::config::Variant;
        let mut eps = synthetic_episodes(16, 12, 2, 3);
        // The demonstration closes its gripper at tick 7.
        for t in 7..12 {
            eps[0].targets[t][cap::JOINTS - 1] = 1.0;
        }
        let model = A3Model::new(tiny_config(Variant::A3rnn), false);
        let params = model.init(1);
        let bounds = a3rnn_data::dataset::compute_bounds(&eps);
        let t = teacher_forced_trace(&model, &params, &bounds, &eps[0]);
        assert_eq!((t.nearest_px.len(), t.reach_end), (12, 7));
        assert!(t.nearest_px.iter().all(|d| d.is_finite() && *d >= 0.0));
        // Deterministic: the same model and episode give the same trace.
        assert_eq!(t, teacher_forced_trace(&model, &params, &bounds, &eps[0]));
        let v = judge(&[t], JudgeRule::default());
        assert_eq!(v.ticks, 7);
    }
}
