//! The real simulator: reset, a few steps, one scripted demonstration and its replay.
//! Needs the venv (`bash scripts/setup.sh`, which `scripts/test.sh` runs first).
use a3rnn_loop::demo::{self, DemoSpec};
use a3rnn_loop::plant::{self, venv, Observation};

fn require_venv() {
    let v = venv::venv_dir();
    assert!(
        venv::venv_ready(&v),
        "the simulator venv is missing or stale at {} — run `bash scripts/setup.sh` \
         (or set A3_VENV to a venv built from host-tools/plant/requirements.txt)",
        v.display()
    );
}

/// Centroid (column, row) of the cube's red pixels in an RGB frame.
fn red_centroid(o: &Observation) -> Option<[f32; 2]> {
    let img = o.image.as_ref()?;
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
    for (i, p) in img.data.chunks(3).enumerate() {
        let (r, g, b) = (p[0] as i32, p[1] as i32, p[2] as i32);
        if r > g + 50 && r > b + 50 {
            sx += (i % img.w as usize) as f32;
            sy += (i / img.w as usize) as f32;
            n += 1.0;
        }
    }
    (n > 0.0).then(|| [sx / n, sy / n])
}

#[test]
fn plant_renders_upright_frames_moves_to_joint_targets_and_a_demo_lifts_the_cube() {
    require_venv();
    let mut p = plant::start().expect("the plant starts");
    assert_eq!((p.hello().img_w, p.hello().img_h), (64, 64));

    let o = p.reset([0.0, 0.1], 0.0, 7, true).unwrap();
    let img = o.image.as_ref().expect("a rendered frame");
    assert_eq!((img.w, img.h, img.data.len()), (64, 64, 64 * 64 * 3));
    let distinct: std::collections::BTreeSet<u8> = img.data.iter().copied().collect();
    assert!(
        distinct.len() > 30,
        "frame looks blank: {} distinct values",
        distinct.len()
    );
    assert!(o.joints.iter().chain(&o.ee_pos).all(|v| v.is_finite()));
    assert!(
        (o.cube_pos[0] - 0.0).abs() < 1e-4 && (o.cube_pos[1] - 0.1).abs() < 1e-4,
        "cube placed where asked: {:?}",
        o.cube_pos
    );

    // The projected cube centre lies on the cube's pixels (upright image, row 0 = top).
    let c = red_centroid(&o).expect("the red cube is visible");
    let d = ((c[0] - o.cube_px[0]).powi(2) + (c[1] - o.cube_px[1]).powi(2)).sqrt();
    assert!(d < 1.5, "cube_px {:?} vs red centroid {c:?}", o.cube_px);
    // The cube at y = +0.1 is right of centre in agentview; the robot base is at the top.
    assert!(o.cube_px[0] > 36.0, "{:?}", o.cube_px);

    // Absolute joint targets: joint 1 goes where it is told.
    let mut target = o.joints;
    target[0] += 0.2;
    let mut last = o.clone();
    for _ in 0..8 {
        last = p.step(target, 0.0, demo::STEPS_PER_TICK, false).unwrap();
    }
    assert!(last.image.is_none(), "no render unless asked");
    assert!(
        (last.joints[0] - target[0]).abs() < 0.02,
        "{} vs {}",
        last.joints[0],
        target[0]
    );
    assert!(last.joints.iter().all(|v| v.is_finite()));

    // Same reset, same seed: the same observation (the replay relies on it).
    let again = p.reset([0.0, 0.1], 0.0, 7, true).unwrap();
    assert_eq!(again.joints, o.joints);
    assert_eq!(again.image, o.image);

    let spec = DemoSpec::new(1, [0.0, 0.0], 42);
    let shown = demo::demonstrate(&mut p, &spec, false).unwrap();
    assert!(shown.lifted(), "the scripted demonstration lifts the cube");
    let replayed = demo::replay(&mut p, &spec, &shown.commands(), true).unwrap();
    assert!(
        replayed.lifted(),
        "replaying the joint targets alone lifts it too"
    );
    let ep = replayed.to_episode().unwrap();
    assert_eq!(ep.len(), demo::TICKS);
    assert_eq!(ep.joints[0][7], 0.0, "gripper starts open");
    assert!(ep.joints[demo::TICKS - 1][7] > 0.9, "and ends closed");
    p.close().unwrap();
}
