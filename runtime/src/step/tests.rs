//! The step's in-crate tests: those that edit a [`Plan`] after boot (its
//! fields are the crate's, so a test outside cannot make a broken plan).

extern crate std;
use super::{status, step, Observation, Plan, Scratch, State, FRAME_BYTES};
use crate::blob::Blob;
use crate::config::cap;
use std::boxed::Box;
use std::vec;
use std::vec::Vec;

/// The committed blob, 8-byte aligned (the blob is read in place as typed
/// slices), and its length in bytes.
fn default_blob() -> (Vec<u64>, usize) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/model.a3b");
    let bytes = std::fs::read(path).expect("models/default/model.a3b");
    let mut words = vec![0u64; bytes.len().div_ceil(8)];
    bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..bytes.len()].copy_from_slice(&bytes);
    (words, bytes.len())
}

/// A plan whose shapes no longer fit its weights (which `Plan::new` never
/// makes; here edited after boot) is not run on part of a buffer: the kernel
/// refuses, and the tick holds the observed joints with `status::REFUSED`.
#[test]
fn a_kernel_refusal_holds_the_observed_joints_and_says_so() {
    let (words, len) = default_blob();
    let blob = Blob::parse(&bytemuck::cast_slice::<u64, u8>(&words)[..len]).expect("blob");
    let plan = Plan::new(&blob).expect("plan");
    let frame = vec![128u8; FRAME_BYTES];
    let mut joints = [0i32; cap::JOINTS];
    joints[0] = 123_456;
    joints[7] = 20_000;
    let obs = Observation {
        image: &frame,
        joints,
    };
    let mut conv_broken = plan;
    conv_broken.trunk2.p.out_c -= 1;
    let mut head_broken = plan;
    head_broken.head_j.p.out_len -= 1;
    for (what, bad) in [("trunk 2", conv_broken), ("joint head", head_broken)] {
        let (mut state, mut scratch) = (Box::<State>::default(), Box::<Scratch>::default());
        let cmd = step(&bad, &mut state, &mut scratch, &obs);
        assert_eq!(cmd.status, status::REFUSED, "{what}");
        assert_eq!(cmd.joints, joints, "{what}: the observed joints are held");
        assert_eq!((cmd.n_td, cmd.n_bu), (0, 0), "{what}");
    }
    let (mut state, mut scratch) = (Box::<State>::default(), Box::<Scratch>::default());
    let cmd = step(&plan, &mut state, &mut scratch, &obs);
    assert_eq!(cmd.status & status::REFUSED, 0);
    assert_ne!(cmd.joints, joints, "the planned step runs the model");
}
