//! The trainer's f32 model as a closed-loop [`Policy`] of `a3rnn-loop`: this
//! crate implements the loop's trait, so the loop never depends on the trainer.
use crate::api::{ParamStore, Trainable};
use a3rnn_loop::control::{Action, Gripper, Policy};
use a3rnn_loop::plant::protocol::ARM_JOINTS;
use a3rnn_runtime::config::{cap, JointBounds};
use anyhow::{ensure, Result};

/// The trainer's f32 model as a policy.
pub struct TrainablePolicy<'m, M: Trainable> {
    model: &'m M,
    params: &'m ParamStore,
    bounds: JointBounds,
    state: M::State,
    gripper: Gripper,
}

impl<'m, M: Trainable> TrainablePolicy<'m, M> {
    /// A policy over `model` with `params`, normalising with `bounds`.
    pub fn new(model: &'m M, params: &'m ParamStore, bounds: JointBounds) -> Self {
        TrainablePolicy {
            model,
            params,
            bounds,
            state: model.zero_state(),
            gripper: Gripper::default(),
        }
    }
}

impl<M: Trainable> Policy for TrainablePolicy<'_, M> {
    fn reset(&mut self) -> Result<()> {
        self.state = self.model.zero_state();
        self.gripper = Gripper::default();
        Ok(())
    }
    fn act(&mut self, image: &[u8], arm: &[f32; ARM_JOINTS]) -> Result<Action> {
        let mut raw = [0.0f32; cap::JOINTS];
        raw[..ARM_JOINTS].copy_from_slice(arm);
        raw[ARM_JOINTS] = self.gripper.input();
        let view = self.model.step(
            self.params,
            &mut self.state,
            image,
            &self.bounds.normalize(&raw),
        );
        ensure!(
            view.joints_next.len() == cap::JOINTS,
            "the model predicted {} joint values, expected {}",
            view.joints_next.len(),
            cap::JOINTS
        );
        let mut pred = [0.0f32; cap::JOINTS];
        pred.copy_from_slice(&view.joints_next);
        let next = self.bounds.denormalize(&pred);
        ensure!(
            next.iter().all(|v| v.is_finite()),
            "the model predicted non-finite joints {next:?}"
        );
        let mut targets = [0.0f32; ARM_JOINTS];
        targets.copy_from_slice(&next[..ARM_JOINTS]);
        Ok(Action {
            targets,
            gripper: self.gripper.command(next[ARM_JOINTS]),
            td_points: view.td_points,
            bu_points: view.bu_points,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::api::{ParamStore, TickView, Trainable};
    use a3rnn_loop::control::{run_episode, ClosedLoopPlant};
    use a3rnn_loop::plant::protocol::{Image, Observation};
    use a3rnn_runtime::config::JointBounds;

    /// Moves each joint to its target; "lifts" once the gripper is closed with
    /// joint 0 above 0.5.
    struct FakePlant {
        joints: [f32; 7],
        gripper: f32,
        commands: Vec<([f32; 7], f32)>,
    }

    fn obs(joints: [f32; 7], success: bool) -> Observation {
        Observation {
            tick: 0,
            sim_time: 0.0,
            joints,
            joint_vel: [0.0; 7],
            fingers: [0.0; 2],
            cube_pos: [0.0; 3],
            cube_quat: [0.0, 0.0, 0.0, 1.0],
            cube_px: [32.0; 2],
            ee_pos: [0.0; 3],
            ee_rot: [0.0; 9],
            jacobian: [0.0; 42],
            success,
            image: Some(Image {
                w: 64,
                h: 64,
                data: vec![128; 64 * 64 * 3],
            }),
        }
    }

    impl ClosedLoopPlant for FakePlant {
        fn reset_at(&mut self, _: [f32; 2], _: u64) -> Result<Observation> {
            self.joints = [0.0; 7];
            Ok(obs(self.joints, false))
        }
        fn command(&mut self, t: [f32; 7], g: f32, repeat: u16) -> Result<Observation> {
            assert_eq!(repeat, 5);
            self.joints = t;
            self.gripper = g;
            self.commands.push((t, g));
            Ok(obs(t, g == 1.0 && t[0] > 0.5))
        }
    }

    /// Predicts "joint 0 rises by 0.25 of the range, the gripper closes";
    /// records the gripper inputs it is fed.
    #[derive(Default)]
    struct Ramp {
        gripper_inputs: std::cell::RefCell<Vec<f32>>,
    }
    impl Trainable for Ramp {
        fn init(&self, _: u64) -> ParamStore {
            ParamStore::default()
        }
        fn forward_backward(
            &self,
            _: &mut ParamStore,
            _: &crate::api::Batch,
            _: &crate::api::TrainConfig,
            _: u64,
        ) -> (crate::api::LossTerms, crate::api::AttnMetrics) {
            Default::default()
        }
        type State = ();
        fn zero_state(&self) {}
        fn step(&self, _: &ParamStore, _: &mut (), image: &[u8], j: &[f32]) -> TickView {
            assert_eq!(image.len(), 64 * 64 * 3);
            self.gripper_inputs.borrow_mut().push(j[7]);
            let mut next = j.to_vec();
            next[0] += 0.25;
            next[7] = 1.0;
            TickView {
                joints_next: next,
                ..Default::default()
            }
        }
    }

    #[test]
    fn closed_loop_denormalises_smooths_the_gripper_and_detects_the_lift() {
        let bounds = JointBounds {
            min: [-1.0; 8],
            max: [1.0; 8],
        };
        let mut plant = FakePlant {
            joints: [0.0; 7],
            gripper: 0.0,
            commands: Vec::new(),
        };
        let model = Ramp::default();
        let params = ParamStore::default();
        let mut policy = TrainablePolicy::new(&model, &params, bounds);
        let lifted = run_episode(&mut policy, &mut plant, [0.0, 0.0], 1, 20, 5).unwrap();
        assert_eq!(lifted.approach.closed_at, Some(0));
        let lifted = lifted.lifted_at;
        // Joint 0 (range 2): normalised 0.5 → 0.75 is 0.5 rad, then 1.0 rad; the
        // gripper closes at once and its smoothed input goes 0 → 0.5 (normalised 0.5 → 0.75).
        assert_eq!(
            plant.commands[0],
            ([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0)
        );
        assert_eq!(plant.commands[1].0[0], 1.0);
        assert_eq!(*model.gripper_inputs.borrow(), vec![0.5, 0.75]);
        // The flag is up on the observation after tick 1's command.
        assert_eq!(lifted, Some(2));
        assert_eq!(plant.commands.len(), 2, "stops stepping once lifted");
    }

    /// Like [`Ramp`], with TD points at `look` (image px).
    struct Looker {
        look: [f32; 2],
    }
    impl Trainable for Looker {
        fn init(&self, _: u64) -> ParamStore {
            ParamStore::default()
        }
        fn forward_backward(
            &self,
            _: &mut ParamStore,
            _: &crate::api::Batch,
            _: &crate::api::TrainConfig,
            _: u64,
        ) -> (crate::api::LossTerms, crate::api::AttnMetrics) {
            Default::default()
        }
        type State = ();
        fn zero_state(&self) {}
        fn step(&self, _: &ParamStore, _: &mut (), _: &[u8], j: &[f32]) -> TickView {
            let f = |px: f32| a3rnn_runtime::coords::image_px_to_feat(px);
            let mut next = j.to_vec();
            next[0] += 0.25;
            next[7] = 1.0;
            TickView {
                joints_next: next,
                td_points: vec![[f(self.look[0]), f(self.look[1])], [0.0, 0.0]],
                ..Default::default()
            }
        }
    }

    #[test]
    fn the_closed_loop_records_where_td_looked_and_the_judge_reads_it() {
        use a3rnn_loop::judge::{judge, JudgeRule};
        let bounds = JointBounds {
            min: [-1.0; 8],
            max: [1.0; 8],
        };
        let params = ParamStore::default();
        let run = |look: [f32; 2]| {
            let mut plant = FakePlant {
                joints: [0.0; 7],
                gripper: 0.0,
                commands: Vec::new(),
            };
            let model = Looker { look };
            let mut policy = TrainablePolicy::new(&model, &params, bounds);
            run_episode(&mut policy, &mut plant, [0.0, 0.0], 1, 20, 5).unwrap()
        };
        // The fake plant's cube is at (32, 32); the gripper closes at tick 0, so the
        // reach phase is empty: nothing to judge, not settled.
        let on = run([32.0, 33.0]);
        assert_eq!(
            on.attention.nearest_px.len(),
            2,
            "one distance per tick acted on"
        );
        assert!(on
            .attention
            .nearest_px
            .iter()
            .all(|&d| (d - 1.0).abs() < 1e-4));
        assert_eq!(on.attention.reach_end, 0);
        assert!(!judge(std::slice::from_ref(&on.attention), JudgeRule::default()).settled);
        // With the whole episode as reach phase: on the cube settles, a corner does not.
        let whole = |mut t: a3rnn_loop::judge::Trace| {
            t.reach_end = t.nearest_px.len();
            judge(&[t], JudgeRule::default())
        };
        assert!(whole(on.attention).settled);
        assert!(!whole(run([1.0, 1.0]).attention).settled);
    }
}
