//! Where does a closed loop leave the demonstration? For the first
//! demonstration at each cube place, runs the checkpoint in closed loop from
//! that demonstration's own reset (same cube place, same seed) and prints,
//! every 10 ticks, the RMS of the normalised joint difference between the
//! closed loop and the demonstration, and the grip-site-to-cube distance.
//!
//! `cargo run --release -p a3rnn-train --example closed_loop_trace -- CKPT DEMOS`
use a3rnn_data::dataset::Dataset;
use a3rnn_loop::control::{run_episode, ClosedLoopPlant};
use a3rnn_loop::demo::STEPS_PER_TICK;
use a3rnn_loop::plant::protocol::{Observation, ARM_JOINTS};
use a3rnn_loop::plant::Plant;
use a3rnn_train::checkpoint::Checkpoint;
use a3rnn_train::model::A3Model;
use a3rnn_train::policy::TrainablePolicy;
use anyhow::Context;

/// The real plant, keeping every observation.
struct Recording {
    plant: Plant,
    seen: Vec<Observation>,
}

impl ClosedLoopPlant for Recording {
    fn reset_at(&mut self, cube_xy: [f32; 2], seed: u64) -> anyhow::Result<Observation> {
        let o = self.plant.reset_at(cube_xy, seed)?;
        self.seen = vec![o.clone()];
        Ok(o)
    }
    fn command(
        &mut self,
        targets: [f32; ARM_JOINTS],
        gripper: f32,
        repeat: u16,
    ) -> anyhow::Result<Observation> {
        let o = self.plant.command(targets, gripper, repeat)?;
        self.seen.push(o.clone());
        Ok(o)
    }
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let ckpt = Checkpoint::load(a.get(1).context("CKPT")?.as_ref())?;
    let ds = Dataset::load_mcap(a.get(2).context("DEMOS")?)?;
    let (model, params) = A3Model::from_checkpoint(&ckpt)?;
    let bounds = ckpt.bounds;
    let mut rec = Recording {
        plant: a3rnn_loop::plant::start()?,
        seen: Vec::new(),
    };
    let mut places: Vec<u32> = ds.episodes.iter().map(|e| e.place).collect();
    places.dedup();
    for pl in places {
        let e = ds
            .episodes
            .iter()
            .find(|e| e.place == pl)
            .context("place")?;
        let ticks = e.joints.len();
        let mut policy = TrainablePolicy::new(&model, &params, bounds);
        let out = run_episode(
            &mut policy,
            &mut rec,
            e.cube_xy,
            e.seed,
            ticks,
            STEPS_PER_TICK,
        )?;
        println!(
            "place {pl} (cube y {:+.3}): lifted {:?}, closest {:.3} m",
            e.cube_xy[1], out.lifted_at, out.approach.closest_m
        );
        for (t, o) in rec.seen.iter().enumerate().step_by(10) {
            let mut raw = e.joints[t.min(ticks - 1)];
            let demo = bounds.normalize(&raw);
            raw[..ARM_JOINTS].copy_from_slice(&o.joints);
            let got = bounds.normalize(&raw);
            let rms = ((0..ARM_JOINTS)
                .map(|i| (got[i] - demo[i]).powi(2))
                .sum::<f32>()
                / ARM_JOINTS as f32)
                .sqrt();
            let d = (0..3)
                .map(|i| (o.ee_pos[i] - o.cube_pos[i]).powi(2))
                .sum::<f32>()
                .sqrt();
            println!(
                "  tick {t:3}: joints off the demo (RMS, normalised) {rms:.3}, grip–cube {d:.3} m"
            );
        }
    }
    rec.plant.close()?;
    Ok(())
}
