//! `a3 eval`'s closed loop on the real simulator, driven by an oracle "model"
//! that predicts a recorded demonstration's commands: the loop must feed the
//! model exactly what the dataset records (joints, smoothed gripper), and the
//! commands it issues must lift the cube like the demonstration did.
//! Needs the venv (`bash scripts/setup.sh`, which `scripts/test.sh` runs first).
use a3rnn_loop::control::run_episode;
use a3rnn_loop::demo::{self, DemoSpec};
use a3rnn_loop::plant::{self, venv};
use a3rnn_runtime::config::{cap, JointBounds};
use a3rnn_train::api::{
    AttnMetrics, Batch, LossTerms, ParamStore, TickView, TrainConfig, Trainable,
};
use a3rnn_train::policy::TrainablePolicy;
use std::cell::RefCell;

/// Predicts, at tick t, the demonstration's command of tick t, and records
/// the (de-normalised) inputs it was given.
struct Oracle {
    commands: Vec<[f32; cap::JOINTS]>,
    bounds: JointBounds,
    inputs: RefCell<Vec<[f32; cap::JOINTS]>>,
}

impl Trainable for Oracle {
    fn init(&self, _: u64) -> ParamStore {
        ParamStore::default()
    }
    fn forward_backward(
        &self,
        _: &mut ParamStore,
        _: &Batch,
        _: &TrainConfig,
        _: u64,
    ) -> (LossTerms, AttnMetrics) {
        (LossTerms::default(), AttnMetrics::default())
    }
    type State = usize;
    fn zero_state(&self) -> usize {
        0
    }
    fn step(&self, _: &ParamStore, t: &mut usize, image: &[u8], joints: &[f32]) -> TickView {
        assert_eq!(image.len(), 64 * 64 * 3);
        let mut j = [0.0; cap::JOINTS];
        j.copy_from_slice(joints);
        self.inputs.borrow_mut().push(self.bounds.denormalize(&j));
        let next = self.bounds.normalize(&self.commands[*t]);
        *t += 1;
        TickView {
            joints_next: next.to_vec(),
            ..Default::default()
        }
    }
}

#[test]
fn eval_loop_feeds_the_recorded_inputs_and_an_oracle_lifts_the_cube() {
    assert!(
        venv::venv_ready(&venv::venv_dir()),
        "the simulator venv is missing — run `bash scripts/setup.sh`"
    );
    let mut p = plant::start().expect("the plant starts");
    let spec = DemoSpec::new(2, [0.0, 0.1], 77);
    let shown = demo::demonstrate(&mut p, &spec, true).unwrap();
    assert!(shown.lifted(), "the demonstration lifts the cube");
    let ep = shown.to_episode().unwrap();

    let oracle = Oracle {
        commands: ep.targets.clone(),
        // Wide bounds, so normalising is a plain affine map on every dimension.
        bounds: JointBounds {
            min: [-4.0; cap::JOINTS],
            max: [4.0; cap::JOINTS],
        },
        inputs: RefCell::new(Vec::new()),
    };
    let params = ParamStore::default();
    let mut policy = TrainablePolicy::new(&oracle, &params, oracle.bounds);
    let lifted = run_episode(
        &mut policy,
        &mut p,
        spec.cube_xy,
        spec.seed,
        demo::TICKS,
        demo::STEPS_PER_TICK,
    )
    .unwrap();
    p.close().unwrap();

    assert!(
        lifted.approach.closest_m < 0.02,
        "the grip site came within {} m of the cube",
        lifted.approach.closest_m
    );
    let closed = lifted.approach.closed_at.expect("the gripper closed");
    let shown_closed = ep
        .targets
        .iter()
        .position(|c| c[cap::JOINTS - 1] > 0.5)
        .expect("the demonstration closes the gripper");
    assert_eq!(
        closed, shown_closed,
        "the loop closed at another tick than the demonstration's command"
    );
    let t = lifted
        .lifted_at
        .expect("the oracle's commands lift the cube in closed loop");
    assert!(
        t > spec.plan.close_at,
        "lifted at tick {t}, before the gripper even closed (tick {})",
        spec.plan.close_at
    );
    let inputs = oracle.inputs.borrow();
    assert_eq!(inputs.len(), t, "one model step per tick until the lift");
    for (t, (got, want)) in inputs.iter().zip(&ep.joints).enumerate() {
        for k in 0..cap::JOINTS {
            assert!(
                (got[k] - want[k]).abs() < 1e-3,
                "tick {t} input {k}: loop fed {} , the dataset records {}",
                got[k],
                want[k]
            );
        }
    }
}
