//! Plant protocol v2 and the bridge's failure reports, without the simulator.
use a3rnn_loop::plant::protocol::{
    self, H5Array, H5Data, Hello, HelloFrame, Image, ModelInfo, Observation, ProtocolError, Reply,
    Request, OBS_FIXED_BYTES, VERSION,
};
use a3rnn_loop::plant::{Plant, PlantError};
use std::process::Command;
use std::time::Duration;

fn obs(image: Option<Image>) -> Observation {
    let mut jac = [0.0f32; 42];
    for (i, v) in jac.iter_mut().enumerate() {
        *v = i as f32 * 0.25 - 3.0;
    }
    Observation {
        tick: 17,
        sim_time: 1.234_567_890_123,
        joints: [0.1, -0.2, 0.3, -2.6, 0.05, 2.9, 0.78],
        joint_vel: [0.01, 0.02, -0.03, 0.0, 0.5, -0.5, 1e-6],
        fingers: [0.039, -0.039],
        cube_pos: [0.01, -0.1, 0.82],
        cube_quat: [0.0, 0.0, 0.0, 1.0],
        cube_px: [21.5, 33.75],
        ee_pos: [-0.1, 0.0, 1.0],
        ee_rot: [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0],
        jacobian: jac,
        success: true,
        image,
    }
}

fn hello() -> Hello {
    Hello {
        img_w: 64,
        img_h: 64,
        control_freq: 20.0,
        kp: 150.0,
        table_z: 0.8,
        cube_half: [0.021, 0.0205, 0.02],
        n_joints: 7,
        software: "robosuite 1.5.2 mujoco 3.3.7".into(),
    }
}

#[test]
fn requests_round_trip_and_keep_their_documented_sizes() {
    let reqs = [
        Request::Reset {
            cube_xy: [0.0, -0.1],
            yaw: 0.25,
            seed: 0xDEAD_BEEF_0123,
            render: true,
        },
        Request::Step {
            targets: [0.1, 0.2, 0.3, -2.0, 0.0, 2.9, 0.7],
            gripper: 1.0,
            repeat: 2,
            render: false,
        },
        Request::Observe { render: true },
        Request::Quit,
    ];
    // op + payload sizes from ARCHITECTURE.md "Plant protocol v2".
    let sizes = [1 + 3 * 4 + 8 + 1, 1 + 8 * 4 + 2 + 1, 2, 1];
    for (r, n) in reqs.iter().zip(sizes) {
        let b = r.encode();
        assert_eq!(b.len(), n, "{r:?}");
        assert_eq!(&Request::decode(&b).unwrap(), r);
    }
}

#[test]
fn the_import_ops_round_trip_with_length_prefixed_strings_and_f64_states() {
    let reqs = [
        Request::H5Tree {
            path: "/tmp/demo.hdf5".into(),
        },
        Request::H5Attr {
            path: "/tmp/demo.hdf5".into(),
            node: "data".into(),
            name: "env_info".into(),
        },
        Request::H5Read {
            path: "/tmp/é.hdf5".into(),
            node: "data/demo_1/states".into(),
            start: 128,
            count: 64,
        },
        Request::LoadModel {
            xml: "<mujoco/>".into(),
        },
        Request::SetState {
            state: vec![0.05, -1.5, 1e-300],
            render: true,
        },
    ];
    // op + (u32 length + bytes) per string; set_state: op, flags, 8 bytes per number.
    let sizes = [
        1 + 4 + 14,
        1 + 3 * 4 + 14 + 4 + 8,
        1 + 2 * 4 + 12 + 18 + 8,
        1 + 4 + 9,
        2 + 3 * 8,
    ];
    for (r, n) in reqs.iter().zip(sizes) {
        let b = r.encode();
        assert_eq!(b.len(), n, "{r:?}");
        assert_eq!(&Request::decode(&b).unwrap(), r);
    }
    let b = reqs[4].encode();
    assert_eq!((b[0], b[1]), (9, 1), "op set_state, render flag");
    assert_eq!(&b[2..10], &0.05f64.to_le_bytes());
    // A state cut inside a number is refused, not rounded.
    assert!(matches!(
        Request::decode(&b[..b.len() - 3]),
        Err(ProtocolError::Trailing { extra: 5, .. })
    ));
}

#[test]
fn hdf5_arrays_and_model_info_round_trip_and_refuse_short_or_unknown_bodies() {
    let a = H5Array {
        shape: vec![2, 3],
        data: H5Data::F64(vec![0.0, 1.0, 2.0, 3.0, 4.0, f64::MIN_POSITIVE]),
    };
    let b = a.encode();
    assert_eq!(b.len(), 2 + 2 * 4 + 6 * 8);
    assert_eq!(H5Array::decode(&b).unwrap(), a);
    assert!(matches!(
        H5Array::decode(&b[..b.len() - 1]),
        Err(ProtocolError::Truncated { .. })
    ));
    let img = H5Array {
        shape: vec![1, 2, 2, 3],
        data: H5Data::U8((0..12).collect()),
    };
    assert_eq!(H5Array::decode(&img.encode()).unwrap(), img);
    assert_eq!(img.len(), 12);
    let mut bad = img.encode();
    bad[0] = 7;
    assert_eq!(H5Array::decode(&bad), Err(ProtocolError::UnknownDtype(7)));
    let m = ModelInfo {
        nq: 16,
        nv: 15,
        na: 0,
        cube_half: [0.021, 0.0205, 0.02],
    };
    assert_eq!(m.state_len(), 32, "time + qpos + qvel of Lift with a Panda");
    assert_eq!(m.encode().len(), 24, "<III3f>");
    assert_eq!(ModelInfo::decode(&m.encode()).unwrap(), m);
}

#[test]
fn reset_request_bytes_are_little_endian_in_the_documented_order() {
    let b = Request::Reset {
        cube_xy: [1.0, -2.0],
        yaw: 0.0,
        seed: 258,
        render: true,
    }
    .encode();
    assert_eq!(b[0], 1, "op reset");
    assert_eq!(&b[1..5], &1.0f32.to_le_bytes());
    assert_eq!(&b[5..9], &(-2.0f32).to_le_bytes());
    assert_eq!(&b[13..21], &[2, 1, 0, 0, 0, 0, 0, 0]);
    assert_eq!(b[21], 1, "render flag");
}

#[test]
fn observations_round_trip_with_and_without_an_image() {
    let none = obs(None);
    let b = none.encode();
    assert_eq!(b.len(), OBS_FIXED_BYTES);
    assert_eq!(Observation::decode(&b).unwrap(), none);
    let data: Vec<u8> = (0..64 * 64 * 3).map(|i| (i * 7 % 251) as u8).collect();
    let with = obs(Some(Image { w: 64, h: 64, data }));
    let b = with.encode();
    assert_eq!(b.len(), OBS_FIXED_BYTES + 64 * 64 * 3);
    assert_eq!(Observation::decode(&b).unwrap(), with);
}

#[test]
fn observation_fixed_part_matches_plant_py_struct_layout() {
    // plant.py packs "<Id7f7f2f3f4f2f3f9f42fB" then "<HH": 4 + 8 + 79·4 + 1 + 4 bytes.
    assert_eq!(
        OBS_FIXED_BYTES,
        4 + 8 + (7 + 7 + 2 + 3 + 4 + 2 + 3 + 9 + 42) * 4 + 1 + 4
    );
    let b = obs(None).encode();
    assert_eq!(&b[0..4], &17u32.to_le_bytes(), "tick first");
    assert_eq!(
        &b[4..12],
        &1.234_567_890_123f64.to_le_bytes(),
        "then f64 sim time"
    );
    assert_eq!(&b[12..16], &0.1f32.to_le_bytes(), "then joint 1");
    assert_eq!(
        b[OBS_FIXED_BYTES - 5],
        1,
        "success flag before the image size"
    );
}

#[test]
fn malformed_observations_are_refused_with_a_reason() {
    let b = obs(None).encode();
    assert!(matches!(
        Observation::decode(&b[..100]),
        Err(ProtocolError::Truncated { need, got: 100, .. }) if need == OBS_FIXED_BYTES
    ));
    // Claims a 64×64 image but carries 10 bytes.
    let mut bad = b.clone();
    let n = bad.len();
    bad[n - 4..n - 2].copy_from_slice(&64u16.to_le_bytes());
    bad[n - 2..].copy_from_slice(&64u16.to_le_bytes());
    bad.extend_from_slice(&[0; 10]);
    assert!(matches!(
        Observation::decode(&bad),
        Err(ProtocolError::ImageSize {
            need: 12288,
            got: 10,
            ..
        })
    ));
    let mut long = Request::Quit.encode();
    long.push(0);
    assert_eq!(
        Request::decode(&long),
        Err(ProtocolError::Trailing {
            what: "request",
            extra: 1
        })
    );
    assert_eq!(Request::decode(&[10]), Err(ProtocolError::UnknownOp(10)));
}

#[test]
fn hello_round_trips_and_a_wrong_magic_or_version_is_refused() {
    for h in [
        HelloFrame::Ready(hello()),
        HelloFrame::Failed("import failed: no mujoco".into()),
    ] {
        assert_eq!(HelloFrame::decode(&h.encode()).unwrap(), h);
    }
    let mut b = HelloFrame::Ready(hello()).encode();
    b[4..6].copy_from_slice(&(VERSION + 1).to_le_bytes());
    assert_eq!(
        HelloFrame::decode(&b),
        Err(ProtocolError::Version { got: VERSION + 1 })
    );
    b[0] = b'X';
    assert!(matches!(
        HelloFrame::decode(&b),
        Err(ProtocolError::BadMagic(_))
    ));
}

#[test]
fn frames_round_trip_and_a_clean_end_of_stream_is_none() {
    let mut bytes = protocol::frame(b"abc");
    bytes.extend(protocol::frame(b""));
    let mut r = &bytes[..];
    assert_eq!(protocol::read_frame(&mut r).unwrap().unwrap(), b"abc");
    assert_eq!(protocol::read_frame(&mut r).unwrap().unwrap(), b"");
    assert!(protocol::read_frame(&mut r).unwrap().is_none());
    let cut = &protocol::frame(b"abcdef")[..6];
    assert!(protocol::read_frame(&mut &cut[..]).is_err());
    let huge = (protocol::MAX_FRAME as u32 + 1).to_le_bytes();
    assert!(protocol::read_frame(&mut &huge[..]).is_err());
}

#[test]
fn replies_carry_either_a_body_or_the_plants_reason() {
    assert_eq!(
        Reply::decode(&Reply::Ok(b"xyz").encode()).unwrap(),
        Reply::Ok(b"xyz")
    );
    let e = Reply::Err("step: repeat must be at least 1".into());
    assert_eq!(Reply::decode(&e.encode()).unwrap(), e);
    assert_eq!(Reply::decode(&[7]), Err(ProtocolError::UnknownStatus(7)));
}

/// A fake plant: a shell that prints canned frames (from a file) and then behaves as told.
fn fake(frames: &[Vec<u8>], then: &str) -> (tempfile::TempDir, Command) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frames.bin");
    std::fs::write(&path, frames.concat()).unwrap();
    let mut cmd = Command::new("sh");
    cmd.arg("-c")
        .arg(format!("cat '{}'; {then}", path.display()));
    (dir, cmd)
}

const SHORT: Duration = Duration::from_millis(1500);

#[test]
fn a_plant_that_dies_reports_its_exit_code_and_stderr() {
    let (_d, cmd) = fake(&[], "echo 'ImportError: libEGL.so.1 not found' >&2; exit 7");
    let err = Plant::spawn(cmd, SHORT, SHORT).err().expect("must fail");
    let msg = err.to_string();
    assert!(matches!(err, PlantError::Died { .. }), "{msg}");
    assert!(msg.contains("exit code 7"), "{msg}");
    assert!(msg.contains("libEGL.so.1 not found"), "{msg}");
}

#[test]
fn a_plant_that_never_says_hello_times_out_and_is_killed() {
    let (_d, cmd) = fake(&[], "echo loading >&2; sleep 30");
    let t = std::time::Instant::now();
    let err = Plant::spawn(cmd, Duration::from_millis(300), SHORT)
        .err()
        .expect("must time out");
    assert!(
        t.elapsed() < Duration::from_secs(10),
        "the deadline was not kept"
    );
    let msg = err.to_string();
    assert!(matches!(err, PlantError::Timeout { .. }), "{msg}");
    assert!(msg.contains("loading"), "stderr tail missing: {msg}");
}

#[test]
fn a_start_up_failure_carries_the_plants_reason() {
    let hello =
        protocol::frame(&HelloFrame::Failed("environment creation failed: no GL".into()).encode());
    let (_d, cmd) = fake(&[hello], "exit 4");
    let msg = Plant::spawn(cmd, SHORT, SHORT)
        .err()
        .expect("must fail")
        .to_string();
    assert!(msg.contains("no GL"), "{msg}");
}

#[test]
fn the_bridge_decodes_replies_and_times_out_on_a_silent_step() {
    let hello = protocol::frame(&HelloFrame::Ready(hello()).encode());
    let reply = protocol::frame(&Reply::Ok(&obs(None).encode()).encode());
    let refusal = protocol::frame(&Reply::Err("step: non-finite joint target".into()).encode());
    let (_d, cmd) = fake(&[hello, reply, refusal], "sleep 30");
    let mut plant = Plant::spawn(cmd, SHORT, Duration::from_millis(400)).unwrap();
    assert_eq!(plant.hello().kp, 150.0);
    let o = plant.reset([0.0, 0.1], 0.0, 3, false).unwrap();
    assert_eq!(o, obs(None));
    let e = plant.step([0.0; 7], 0.0, 1, false).err().unwrap();
    assert!(e.to_string().contains("non-finite"), "{e}");
    let e = plant.observe(false).err().unwrap();
    assert!(matches!(e, PlantError::Timeout { .. }), "{e}");
}
