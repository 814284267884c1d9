//! `--bench N`: the budget's figures (`budget/m7.toml`, checked by
//! `tests/tests/m7_budget.rs`), measured on the flashed model without a link.
//! N synthetic observations (a fixed pseudo-random image per tick, the Panda's
//! home pose) go through the same `Firmware::feed` the link uses, as encoded
//! frames; each command's `tick_cost` is printed. Then the firmware is booted
//! again with the layer probe and the same N frames run once more: the last
//! tick's instructions per activation point. Lines on stdout, `key value…`:
//!
//! | line | what |
//! |---|---|
//! | `calibration E M` | a loop of E instructions measured as M by the meter |
//! | `tick T INSNS` | the plain firmware's `tick_cost` of tick T |
//! | `probed_tick T INSNS` | the same tick with the probe (its few reads cost a little) |
//! | `layer NAME INSNS` | the last probed tick, per activation point |
//! | `stack_feed BYTES` | deepest stack below the caller during `feed` (decode, step, encode), by painting |
//! | `firmware_struct BYTES` | the `Firmware` value (receive and transmit buffers; the caller's frame) |
//! | `state BYTES`, `scratch BYTES` | the statics of the step |
//! | `statics BYTES` | all of RAM's statics (`.data` + `.bss` + `.uninit`) |
//! | `blob BYTES` | the model blob in flash |
//! | `status S` | the last command's status bits (a model ran: no `SAFE_MODE`) |
use crate::meter::{self, InsnMeter, LayerProbe};
use crate::Out;
use a3rnn_firmware_sim::firmware::{Firmware, Policy};
use a3rnn_firmware_sim::link::{
    self, decode_fw, BootStatus, Command, Dir, Event, FrameReader, FwMsg, HostMsg, FW_FRAME_MAX,
    IMAGE_BYTES, JOINTS,
};
use a3rnn_firmware_sim::model::{boot_model, boot_model_probed, StepPolicy};
use a3rnn_runtime::blob::Act;
use a3rnn_runtime::step::{Scratch, State, SCRATCH_BYTES, STATE_BYTES};
use core::fmt::Write;

/// The Panda's home pose (µrad) and an open gripper.
const HOME: [i32; JOINTS] = [0, -785_398, 0, -2_356_194, 0, 1_570_796, 785_398, 0];

/// Encode the observation of `tick` into `frame` (the image built in place
/// in `image`); the frame's length.
fn observation(tick: u32, image: &mut [u8], payload: &mut [u8], frame: &mut [u8]) -> usize {
    let mut x = 0x9E37_79B9u32 ^ tick.wrapping_mul(0x85EB_CA6B);
    for b in image.iter_mut() {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        *b = (x >> 24) as u8;
    }
    let msg = HostMsg::Observation {
        image,
        joints: HOME,
    };
    match link::encode(Dir::HostToFw, tick, &msg, payload, frame) {
        Ok(f) => f.len(),
        Err(_) => 0,
    }
}

/// Feed one frame; the command that came back, if any.
fn feed_one<P: Policy>(fw: &mut Firmware<P>, frame: &[u8], m: &mut InsnMeter) -> Option<Command> {
    let mut got = None;
    fw.feed(frame, m, &mut |out: &[u8]| {
        let mut r = FrameReader::<FW_FRAME_MAX>::new(Dir::FwToHost);
        let mut rest = out;
        while !rest.is_empty() {
            let (ev, r2) = r.next(rest);
            rest = r2;
            if let Some(Event::Frame(f)) = ev {
                if let Ok(FwMsg::Command(c)) = decode_fw(f.payload) {
                    got = Some(c);
                }
            }
        }
    });
    got
}

/// Run the bench and exit (0, or 1 if a tick gave no command).
pub fn run(
    image: &'static [u8],
    state: &'static mut State,
    scratch: &'static mut Scratch,
    n: u32,
    mut out: Out,
    bufs: (&mut [u8], &mut [u8], &mut [u8]),
) -> ! {
    let (img, payload, frame) = bufs;
    let Some(img) = img.get_mut(..IMAGE_BYTES) else {
        crate::semi::exit(1)
    };
    let (e, m) = meter::calibrate(1_000_000);
    let _ = writeln!(out, "calibration {e} {m}");
    let mut ok = true;
    let mut status = 0u16;
    {
        let mut fw: Firmware<StepPolicy> = boot_model(image, state, scratch);
        if let BootStatus::Ready { blob_len, .. } = fw.hello().boot {
            let _ = writeln!(out, "blob {blob_len}");
        }
        let mut meter = InsnMeter::new();
        let mut deepest = 0usize;
        for t in 1..=n {
            let len = observation(t, img, payload, frame);
            let top = crate::paint_below_sp();
            let c = feed_one(&mut fw, frame.get(..len).unwrap_or(&[]), &mut meter);
            deepest = deepest.max(crate::painted_depth(top));
            match c {
                Some(c) => {
                    status = c.status.bits();
                    let _ = writeln!(out, "tick {t} {}", c.tick_cost);
                }
                None => ok = false,
            }
        }
        let _ = writeln!(out, "stack_feed {deepest}");
        let _ = writeln!(
            out,
            "firmware_struct {}",
            core::mem::size_of::<Firmware<StepPolicy>>()
        );
    }
    {
        let mut fw = boot_model_probed(image, state, scratch, LayerProbe::new());
        let mut meter = InsnMeter::new();
        let mut before = [0u64; meter::ACTS];
        for t in 1..=n {
            let len = observation(t, img, payload, frame);
            if let Some(p) = fw.policy() {
                before = p.probe().insns;
            }
            match feed_one(&mut fw, frame.get(..len).unwrap_or(&[]), &mut meter) {
                Some(c) => {
                    let _ = writeln!(out, "probed_tick {t} {}", c.tick_cost);
                }
                None => ok = false,
            }
        }
        if let Some(p) = fw.policy() {
            let insns = p.probe().insns.iter().zip(&before);
            for (act, (&now, &then)) in Act::ALL.iter().zip(insns) {
                let d = now.wrapping_sub(then);
                if d > 0 {
                    let _ = writeln!(out, "layer {} {d}", act.name());
                }
            }
        }
    }
    let _ = writeln!(out, "state {STATE_BYTES}");
    let _ = writeln!(out, "scratch {SCRATCH_BYTES}");
    let _ = writeln!(out, "statics {}", crate::statics_bytes());
    let _ = writeln!(out, "status {status}");
    crate::semi::exit(if ok { 0 } else { 1 })
}
