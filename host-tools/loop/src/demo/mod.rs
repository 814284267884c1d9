//! The scripted demonstrator: reach above the cube, descend, grasp, lift — 120 ticks.
//!
//! One tick holds one command for [`STEPS_PER_TICK`] control steps of the plant
//! (20 Hz → 0.1 s per tick, 12 s per demonstration): the same command rate the
//! learned controller has, so a demonstration is exactly a sequence of per-tick
//! joint targets, and replaying those targets alone must reproduce it. The
//! grip-site path is a minimum-jerk curve between way-points, so the motion is
//! smooth at this rate; differential IK on the plant's Jacobian turns it into
//! joint targets each tick (closed loop on the measured joints).
pub mod ik;

use crate::plant::protocol::ARM_JOINTS;
use crate::plant::{Observation, Plant};
use a3rnn_data::dataset::{DemosInfo, Episode};
use a3rnn_runtime::config::cap;
use rand::{rngs::SmallRng, Rng, SeedableRng};
use std::collections::BTreeMap;

/// Ticks per demonstration (the paper's sequence length).
pub const TICKS: usize = 120;
/// Plant control steps per tick (20 Hz control → a 0.1 s tick).
pub const STEPS_PER_TICK: u16 = 2;
/// Weight of the newest gripper command in the recorded gripper value (exponential
/// smoothing: `s ← s + GRIPPER_SMOOTH·(g − s)`; reaches 94% in four ticks).
pub const GRIPPER_SMOOTH: f32 = a3rnn_runtime::gripper::SMOOTH;

/// A rectangle of the table that a collection draws its cube places from, uniformly (as
/// robosuite's `UniformRandomSampler` does with its `x_range`/`y_range`), metres in the
/// task's table frame. Built checked: ranges ordered and on the table.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Region {
    x: [f32; 2],
    y: [f32; 2],
}

impl Region {
    /// The region `x[0] ≤ x ≤ x[1]`, `y[0] ≤ y ≤ y[1]`; refused when a range is reversed
    /// or not finite, or a corner is off the plant's table (`plant::check_place`).
    pub fn new(x: [f32; 2], y: [f32; 2]) -> anyhow::Result<Region> {
        for (name, r) in [("x", x), ("y", y)] {
            anyhow::ensure!(
                r[0].is_finite() && r[1].is_finite() && r[0] <= r[1],
                "region {name} range {}:{}: write it FROM:TO with FROM ≤ TO (metres)",
                r[0],
                r[1]
            );
        }
        for (cx, cy) in [(x[0], y[0]), (x[1], y[1])] {
            crate::plant::check_place("region corner", [cx, cy])?;
        }
        Ok(Region { x, y })
    }

    /// The x range, metres.
    pub fn x(&self) -> [f32; 2] {
        self.x
    }

    /// The y range, metres.
    pub fn y(&self) -> [f32; 2] {
        self.y
    }

    /// `n` places drawn uniformly from the region, a function of `seed` alone.
    pub fn sample(&self, n: usize, seed: u64) -> Vec<[f32; 2]> {
        let mut rng = SmallRng::seed_from_u64(seed ^ 0xA3_2E61_0000);
        let mut draw = |r: [f32; 2]| {
            if r[0] == r[1] {
                r[0]
            } else {
                rng.gen_range(r[0]..=r[1])
            }
        };
        (0..n).map(|_| [draw(self.x), draw(self.y)]).collect()
    }

    /// Whether `p` lies in the region.
    pub fn contains(&self, p: [f32; 2]) -> bool {
        (self.x[0]..=self.x[1]).contains(&p[0]) && (self.y[0]..=self.y[1]).contains(&p[1])
    }

    /// `X0:X1,Y0:Y1`, as `a3 collect --region` takes it.
    pub fn spec(&self) -> String {
        format!("{}:{},{}:{}", self.x[0], self.x[1], self.y[0], self.y[1])
    }
}

/// The metadata every demonstration recording carries (`a3 collect`'s and `a3 import`'s):
/// the tick, the plant's software and gains, the ticks per demonstration, the gripper rule
/// and the cube. `ticks` is the recording's episode length.
pub fn recording_info(hello: &crate::plant::Hello, ticks: usize) -> DemosInfo {
    let mut facts = BTreeMap::new();
    facts.insert("plant".into(), hello.software.clone());
    facts.insert("control_freq".into(), hello.control_freq.to_string());
    facts.insert("kp".into(), hello.kp.to_string());
    facts.insert("steps_per_tick".into(), STEPS_PER_TICK.to_string());
    facts.insert("ticks".into(), ticks.to_string());
    facts.insert("gripper_smooth".into(), GRIPPER_SMOOTH.to_string());
    facts.insert("cube_half".into(), format!("{:?}", hello.cube_half));
    DemosInfo {
        tick_seconds: STEPS_PER_TICK as f64 / hello.control_freq as f64,
        facts,
    }
}

/// The recorded gripper value after a tick that issued command `g` from `s`.
pub fn smooth_gripper(s: f32, g: f32) -> f32 {
    s + GRIPPER_SMOOTH * (g - s)
}

/// When and where the scripted motion goes; one per demonstration.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// Last tick of the reach to the point above the cube.
    pub reach_end: usize,
    /// Last tick of the descent to the grasp height.
    pub descend_end: usize,
    /// Tick at which the gripper closes.
    pub close_at: usize,
    /// First tick of the lift.
    pub lift_start: usize,
    /// Last tick of the lift (held until tick 119).
    pub lift_end: usize,
    /// Height of the approach point above the cube centre, metres.
    pub approach_h: f32,
    /// Height of the grip site above the cube centre when grasping, metres.
    pub grasp_dz: f32,
    /// Height of the lift above the cube's resting centre, metres.
    pub lift_h: f32,
}

impl Plan {
    /// The plan without variation.
    pub fn nominal() -> Plan {
        Plan {
            reach_end: 38,
            descend_end: 62,
            close_at: 64,
            lift_start: 76,
            lift_end: 108,
            approach_h: 0.10,
            grasp_dz: 0.0,
            lift_h: 0.15,
        }
    }

    /// The nominal plan with small seeded variation in timing and heights.
    pub fn varied(rng: &mut SmallRng) -> Plan {
        let n = Plan::nominal();
        let jitter = |rng: &mut SmallRng, base: usize, by: i64| {
            (base as i64 + rng.gen_range(-by..=by)) as usize
        };
        let reach_end = jitter(rng, n.reach_end, 4);
        let descend_end = jitter(rng, reach_end + (n.descend_end - n.reach_end), 3);
        let close_at = descend_end + (n.close_at - n.descend_end);
        let lift_start = close_at + (n.lift_start - n.close_at);
        let lift_end = jitter(rng, lift_start + (n.lift_end - n.lift_start), 3).min(TICKS - 4);
        Plan {
            reach_end,
            descend_end,
            close_at,
            lift_start,
            lift_end,
            approach_h: n.approach_h + rng.gen_range(-0.015..=0.015),
            grasp_dz: n.grasp_dz + rng.gen_range(-0.003..=0.003),
            lift_h: n.lift_h + rng.gen_range(-0.02..=0.02),
        }
    }
}

/// One demonstration to record.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoSpec {
    /// Which cube place (0-based).
    pub place: u32,
    /// Cube (x, y) on the table at reset, metres.
    pub cube_xy: [f32; 2],
    /// Seed of the plant's reset and of this demonstration's variation.
    pub seed: u64,
    /// The motion.
    pub plan: Plan,
}

impl DemoSpec {
    /// A demonstration at `place_xy` with per-demonstration variation drawn from `seed`:
    /// the cube within ±5 mm of the place, the plan's timing and heights.
    pub fn new(place: u32, place_xy: [f32; 2], seed: u64) -> DemoSpec {
        let mut rng = SmallRng::seed_from_u64(seed ^ 0xA3D3_0000);
        let cube_xy = [
            place_xy[0] + rng.gen_range(-0.005..=0.005),
            place_xy[1] + rng.gen_range(-0.005..=0.005),
        ];
        DemoSpec {
            place,
            cube_xy,
            seed,
            plan: Plan::varied(&mut rng),
        }
    }
}

/// One tick's command: absolute joint targets and the gripper (0 open, 1 closed).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command {
    /// Joint targets, radians.
    pub targets: [f32; ARM_JOINTS],
    /// Gripper command.
    pub gripper: f32,
}

/// One recorded tick: what was observed, and what was commanded next.
#[derive(Clone, Debug, PartialEq)]
pub struct Tick {
    /// Observation at the start of the tick.
    pub obs: Observation,
    /// Recorded gripper value at this tick (smoothed past commands).
    pub gripper_state: f32,
    /// Command issued at this tick (held until the next).
    pub command: Command,
}

/// A finished run of [`TICKS`] ticks.
#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    /// What was run.
    pub spec: DemoSpec,
    /// The ticks.
    pub ticks: Vec<Tick>,
    /// Observation after the last command.
    pub last: Observation,
}

impl Recording {
    /// The Lift task's success flag after the last command: the cube is lifted.
    pub fn lifted(&self) -> bool {
        self.last.success
    }

    /// The commands alone, for a replay.
    pub fn commands(&self) -> Vec<Command> {
        self.ticks.iter().map(|t| t.command).collect()
    }

    /// The recording as a dataset episode. Needs every tick rendered.
    pub fn to_episode(&self) -> anyhow::Result<Episode> {
        let mut e = Episode {
            cube_xy: self.spec.cube_xy,
            place: self.spec.place,
            seed: self.spec.seed,
            ..Episode::default()
        };
        for (t, k) in self.ticks.iter().enumerate() {
            let img = k
                .obs
                .image
                .as_ref()
                .ok_or_else(|| anyhow::anyhow!("tick {t} of the recording has no image"))?;
            if img.data.len() != a3rnn_data::dataset::FRAME_BYTES {
                anyhow::bail!("tick {t}: image is {}×{}, expected 64×64", img.w, img.h);
            }
            e.images.extend_from_slice(&img.data);
            e.joints.push(joint_state(&k.obs.joints, k.gripper_state));
            e.targets
                .push(joint_state(&k.command.targets, k.command.gripper));
            e.cube_px.push(k.obs.cube_px);
            let (p, q) = (k.obs.cube_pos, k.obs.cube_quat);
            e.cube_pose.push([p[0], p[1], p[2], q[0], q[1], q[2], q[3]]);
            e.fingers.push(k.obs.fingers);
        }
        Ok(e)
    }
}

fn joint_state(arm: &[f32; ARM_JOINTS], gripper: f32) -> [f32; cap::JOINTS] {
    let mut j = [0.0; cap::JOINTS];
    j[..ARM_JOINTS].copy_from_slice(arm);
    j[ARM_JOINTS] = gripper;
    j
}

/// Minimum-jerk blend from 0 to 1 over τ ∈ [0, 1].
fn min_jerk(tau: f32) -> f32 {
    let t = tau.clamp(0.0, 1.0);
    t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)
}

fn lerp3(a: [f32; 3], b: [f32; 3], s: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * s,
        a[1] + (b[1] - a[1]) * s,
        a[2] + (b[2] - a[2]) * s,
    ]
}

/// Where the grip site should be at tick `t`, and the gripper command.
pub fn waypoint(plan: &Plan, start: [f32; 3], cube: [f32; 3], t: usize) -> ([f32; 3], f32) {
    let above = [cube[0], cube[1], cube[2] + plan.approach_h];
    let grasp = [cube[0], cube[1], cube[2] + plan.grasp_dz];
    let lifted = [cube[0], cube[1], cube[2] + plan.lift_h];
    let phase = |a: usize, b: usize| min_jerk((t as f32 - a as f32) / (b - a) as f32);
    let pos = if t <= plan.reach_end {
        lerp3(start, above, phase(0, plan.reach_end))
    } else if t <= plan.descend_end {
        lerp3(above, grasp, phase(plan.reach_end, plan.descend_end))
    } else if t < plan.lift_start {
        grasp
    } else {
        lerp3(grasp, lifted, phase(plan.lift_start, plan.lift_end))
    };
    let grip = if t >= plan.close_at { 1.0 } else { 0.0 };
    (pos, grip)
}

/// Run [`TICKS`] ticks from a reset, asking `policy` for each tick's command.
fn run(
    plant: &mut Plant,
    spec: &DemoSpec,
    render: bool,
    mut policy: impl FnMut(usize, &Observation, &Observation) -> Command,
) -> anyhow::Result<Recording> {
    let first = plant.reset(spec.cube_xy, 0.0, spec.seed, render)?;
    let mut obs = first.clone();
    let mut gripper_state = 0.0f32;
    let mut ticks = Vec::with_capacity(TICKS);
    for t in 0..TICKS {
        let command = policy(t, &first, &obs);
        let next = plant.step(
            command.targets,
            command.gripper,
            STEPS_PER_TICK,
            render && t + 1 < TICKS,
        )?;
        ticks.push(Tick {
            obs,
            gripper_state,
            command,
        });
        gripper_state = smooth_gripper(gripper_state, command.gripper);
        obs = next;
    }
    Ok(Recording {
        spec: spec.clone(),
        ticks,
        last: obs,
    })
}

/// Demonstrate: closed-loop differential IK along the scripted grip-site path.
/// Renders nothing unless `render` (the replay records the frames).
pub fn demonstrate(plant: &mut Plant, spec: &DemoSpec, render: bool) -> anyhow::Result<Recording> {
    let plan = spec.plan.clone();
    run(plant, spec, render, move |t, first, obs| {
        let (pos, gripper) = waypoint(&plan, first.ee_pos, first.cube_pos, t + 1);
        let mut err = [0.0f64; 6];
        for i in 0..3 {
            err[i] = (pos[i] - obs.ee_pos[i]) as f64;
        }
        // Hold the start orientation (gripper pointing down, fingers across the cube).
        let rot = ik::rotation_error(&obs.ee_rot, &first.ee_rot);
        err[3..].copy_from_slice(&rot);
        let dq = ik::dls_step(&obs.jacobian, &err, &obs.joints, &first.joints);
        let mut targets = obs.joints;
        for (q, d) in targets.iter_mut().zip(dq) {
            *q += d as f32;
        }
        Command { targets, gripper }
    })
}

/// Replay recorded commands alone (no feedback) from the same reset.
pub fn replay(
    plant: &mut Plant,
    spec: &DemoSpec,
    commands: &[Command],
    render: bool,
) -> anyhow::Result<Recording> {
    anyhow::ensure!(
        commands.len() == TICKS,
        "replay needs {TICKS} commands, got {}",
        commands.len()
    );
    run(plant, spec, render, |t, _, _| commands[t])
}

#[cfg(test)]
mod tests {
    #[test]
    fn region_sampling_is_seeded_uniform_and_inside() {
        let r = Region::new([-0.05, 0.05], [-0.15, 0.15]).unwrap();
        let a = r.sample(200, 7);
        assert_eq!(a, r.sample(200, 7), "the same seed gives the same places");
        assert_ne!(a, r.sample(200, 8));
        assert!(a.iter().all(|&p| r.contains(p)));
        // Uniform: each half of each axis gets a fair share of 200 draws.
        for k in 0..2 {
            let below = a.iter().filter(|p| p[k] < 0.0).count();
            assert!(
                (70..=130).contains(&below),
                "axis {k}: {below} of 200 below 0"
            );
        }
        let line = Region::new([0.0, 0.0], [-0.1, 0.1]).unwrap();
        assert!(line.sample(20, 1).iter().all(|p| p[0] == 0.0));
        assert_eq!(line.spec(), "0:0,-0.1:0.1");
        let err = |x, y| Region::new(x, y).unwrap_err().to_string();
        assert!(err([0.1, -0.1], [0.0, 0.0]).contains("FROM ≤ TO"));
        assert!(err([0.0, 0.0], [-0.5, 0.0]).contains("within ±"));
        assert!(err([f32::NAN, 0.0], [0.0, 0.0]).contains("region x range"));
    }

    use super::*;

    #[test]
    fn waypoints_start_at_the_start_pass_above_the_cube_and_end_lifted() {
        let plan = Plan::nominal();
        let (start, cube) = ([-0.1, 0.0, 1.0], [0.0, 0.1, 0.82]);
        assert_eq!(waypoint(&plan, start, cube, 0), (start, 0.0));
        let (p, g) = waypoint(&plan, start, cube, plan.reach_end);
        assert!((p[2] - (0.82 + plan.approach_h)).abs() < 1e-6 && g == 0.0);
        let (p, g) = waypoint(&plan, start, cube, plan.close_at);
        assert!((p[2] - 0.82).abs() < 1e-6 && g == 1.0);
        let (p, _) = waypoint(&plan, start, cube, TICKS - 1);
        assert!((p[2] - (0.82 + plan.lift_h)).abs() < 1e-6);
    }

    #[test]
    fn varied_plans_stay_inside_the_episode_and_in_phase_order() {
        let mut rng = SmallRng::seed_from_u64(1);
        for _ in 0..200 {
            let p = Plan::varied(&mut rng);
            assert!(p.reach_end < p.descend_end && p.descend_end < p.close_at);
            assert!(p.close_at < p.lift_start && p.lift_start < p.lift_end);
            assert!(p.lift_end < TICKS);
        }
    }
}
