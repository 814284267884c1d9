//! Does the model's training target drive the plant? Replays each recorded
//! demonstration with the *next observed joint state* `j_{t+1}` (what `a3 train`
//! teaches the model to predict) as the command, through `a3 eval`'s gripper
//! rule, from the demonstration's own reset. If this lifts the cube, a model
//! that predicts its targets well enough can too; the lag of the position
//! controller behind a target is not what fails a closed loop.
//!
//! `cargo run --release -p a3 --example next_state_oracle -- runs/demos.mcap`
use a3rnn_data::dataset::Dataset;
use a3rnn_loop::control::Gripper;
use a3rnn_loop::demo::STEPS_PER_TICK;
use a3rnn_loop::plant::protocol::ARM_JOINTS;
use anyhow::Context;

fn main() -> anyhow::Result<()> {
    let path = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "runs/demos.mcap".into());
    let ds = Dataset::load_mcap(&path).with_context(|| format!("reading {path}"))?;
    let mut plant = a3rnn_loop::plant::start()?;
    let mut lifted_count = 0;
    for e in &ds.episodes {
        let mut obs = plant.reset(e.cube_xy, 0.0, e.seed, false)?;
        let mut gripper = Gripper::default();
        let mut lifted = None;
        for t in 0..e.joints.len() {
            if obs.success {
                lifted = Some(t);
                break;
            }
            let next = &e.joints[(t + 1).min(e.joints.len() - 1)];
            let mut targets = [0.0f32; ARM_JOINTS];
            targets.copy_from_slice(&next[..ARM_JOINTS]);
            let g = gripper.command(next[ARM_JOINTS]);
            obs = plant.step(targets, g, STEPS_PER_TICK, false)?;
        }
        lifted_count += usize::from(lifted.is_some());
        println!(
            "place {} seed {}: {}",
            e.place,
            e.seed,
            lifted.map_or("not lifted".into(), |t| format!("lifted at tick {t}"))
        );
    }
    plant.close()?;
    println!("{lifted_count} of {} lifted", ds.episodes.len());
    Ok(())
}
