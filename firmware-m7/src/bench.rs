//! `--bench N`: the budget's figures (`budget/m7.toml`, checked by
//! `tests/tests/m7_budget.rs`), measured on the flashed model without a link.
//! For each kind of frame of the corpus ([`KINDS`]: pseudo-random noise, and the
//! frames a covered lens, a lamp or a flat wall gives — black, white, grey,
//! saturated red/green/blue, checkers), the firmware boots afresh and N such
//! observations (the Panda's home pose) go through the same `Firmware::feed` the
//! link uses, as encoded frames: each tick's policy cost (`tick_cost`) and the
//! whole feed's (receive, COBS, CRC, decode, step, safety, encode) are printed.
//! Then the firmware is booted again with the layer probe and N noise frames run
//! once more: the last tick's instructions per activation point. Lines on
//! stdout, `key value…`:
//!
//! | line | what |
//! |---|---|
//! | `calibration E M` | a loop of E instructions measured as M by the meter |
//! | `tick T INSNS` | the plain firmware's `tick_cost` of noise tick T |
//! | `frame KIND T TICK FEED` | kind KIND's tick T: the policy's `tick_cost` and the whole `feed` |
//! | `stack_peak BYTES` | deepest stack since reset (boot and every feed), by painting |
//! | `search I INSNS` | the whole feed of candidate I of a seeded search (a flat colour with one rectangle, fresh boot, first tick): random candidates, then hill-climbing from the worst |
//! | `search_worst INSNS R G B X Y W H R2 G2 B2` | the search's worst frame and its cost |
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
use a3rnn_firmware_sim::firmware::{CostMeter, Firmware, Policy};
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

/// The corpus of frame kinds (names as printed).
pub const KINDS: [&str; 8] = [
    "noise", "black", "white", "grey", "red", "green", "blue", "checkers",
];

/// Fill `image` (64×64 RGB, row-major) with frame kind `kind` of [`KINDS`] for `tick`.
fn fill(kind: usize, tick: u32, image: &mut [u8]) {
    let mut x = 0x9E37_79B9u32 ^ tick.wrapping_mul(0x85EB_CA6B);
    for (i, b) in image.iter_mut().enumerate() {
        let (px, ch) = (i / 3, i % 3);
        *b = match kind {
            0 => {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                (x >> 24) as u8
            }
            1 => 0,
            2 => 255,
            3 => 128,
            4..=6 => {
                if ch == kind - 4 {
                    255
                } else {
                    0
                }
            }
            // 8×8-pixel checkers.
            _ => {
                let (row, col) = (px / 64, px % 64);
                if (row / 8 + col / 8) % 2 == 0 {
                    255
                } else {
                    0
                }
            }
        };
    }
}

/// Encode the observation of `tick` (frame kind `kind`) into `frame`, the image
/// built in place in `image`; the frame's length.
fn observation(
    kind: usize,
    tick: u32,
    image: &mut [u8],
    payload: &mut [u8],
    frame: &mut [u8],
) -> usize {
    fill(kind, tick, image);
    let msg = HostMsg::Observation {
        image,
        joints: HOME,
    };
    match link::encode(Dir::HostToFw, tick, &msg, payload, frame) {
        Ok(f) => f.len(),
        Err(_) => 0,
    }
}

/// A searched frame: a flat `base` colour with one rectangle `rect` = (x, y, w, h)
/// (pixels, clipped to the frame) of colour `fill`: flat regions are what defeat the
/// skip paths, so the search looks among them.
#[derive(Clone, Copy)]
struct Cand {
    base: [u8; 3],
    rect: [u8; 4],
    fill: [u8; 3],
}

/// xorshift32: the search's seeded generator (no float, no allocation).
fn next(x: &mut u32) -> u32 {
    *x ^= *x << 13;
    *x ^= *x >> 17;
    *x ^= *x << 5;
    *x
}

impl Cand {
    fn random(x: &mut u32) -> Cand {
        let mut b = || (next(x) >> 24) as u8;
        Cand {
            base: [b(), b(), b()],
            rect: [b() % 64, b() % 64, b() % 64, b() % 64],
            fill: [b(), b(), b()],
        }
    }

    /// One random change: a colour channel or a rectangle coordinate.
    fn mutate(mut self, x: &mut u32) -> Cand {
        let v = (next(x) >> 24) as u8;
        match next(x) % 10 {
            k @ 0..=2 => self.base[k as usize] = v,
            k @ 3..=5 => self.fill[k as usize - 3] = v,
            k => self.rect[k as usize - 6] = v % 64,
        }
        self
    }

    fn draw(&self, image: &mut [u8]) {
        let [x0, y0, w, h] = self.rect.map(usize::from);
        for (i, b) in image.iter_mut().enumerate() {
            let (px, ch) = (i / 3, i % 3);
            let (row, col) = (px / 64, px % 64);
            let inside = (x0..x0 + w).contains(&col) && (y0..y0 + h).contains(&row);
            *b = if inside { self.fill[ch] } else { self.base[ch] };
        }
    }
}

/// Candidates the search tries: random ones, then hill-climbing from the worst.
const SEARCH_RANDOM: u32 = 12;
/// Mutations of the worst so far.
const SEARCH_CLIMB: u32 = 12;

/// A seeded search for the frame whose first tick (fresh boot, the home pose) costs
/// the most whole-feed instructions: prints `search I INSNS` per candidate; the worst.
fn search(
    image: &'static [u8],
    state: &mut State,
    scratch: &mut Scratch,
    (img, payload, frame): (&mut [u8], &mut [u8], &mut [u8]),
    out: &mut Out,
) -> Option<(u64, Cand)> {
    let mut x = 0xA3_5EA5u32;
    let mut best: Option<(u64, Cand)> = None;
    for i in 0..SEARCH_RANDOM + SEARCH_CLIMB {
        let c = match best {
            Some((_, b)) if i >= SEARCH_RANDOM => b.mutate(&mut x),
            _ => Cand::random(&mut x),
        };
        c.draw(img);
        let msg = HostMsg::Observation {
            image: img,
            joints: HOME,
        };
        let len = match link::encode(Dir::HostToFw, 1, &msg, payload, frame) {
            Ok(f) => f.len(),
            Err(_) => return None,
        };
        let mut fw: Firmware<StepPolicy> = boot_model(image, state, scratch);
        let (mut meter, mut whole) = (InsnMeter::new(), InsnMeter::new());
        let t0 = whole.now();
        feed_one(&mut fw, frame.get(..len).unwrap_or(&[]), &mut meter)?;
        let feed = whole.now() - t0;
        let _ = writeln!(out, "search {i} {feed}");
        if best.is_none_or(|(b, _)| feed > b) {
            best = Some((feed, c));
        }
    }
    best
}

/// A loop the compiler cannot remove (feature `budget-canary`).
#[cfg(feature = "budget-canary")]
#[inline(never)]
fn canary_spin(n: u32) {
    let mut x = 0u32;
    for i in 0..n {
        x = core::hint::black_box(x.wrapping_add(i));
    }
    core::hint::black_box(x);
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
    let mut deepest = 0usize;
    let mut peak = crate::stack_high_water();
    for (kind, name) in KINDS.iter().enumerate() {
        let mut fw: Firmware<StepPolicy> = boot_model(image, state, scratch);
        if kind == 0 {
            if let BootStatus::Ready { blob_len, .. } = fw.hello().boot {
                let _ = writeln!(out, "blob {blob_len}");
            }
            // Boot's stack (the blob's checks) since reset, before any repaint.
            peak = peak.max(crate::stack_high_water());
        }
        let mut meter = InsnMeter::new();
        let mut whole = InsnMeter::new();
        for t in 1..=n {
            let len = observation(kind, t, img, payload, frame);
            let top = crate::paint_below_sp();
            let t0 = whole.now();
            let c = feed_one(&mut fw, frame.get(..len).unwrap_or(&[]), &mut meter);
            #[cfg(feature = "budget-canary")]
            if kind == 1 {
                canary_spin(1_000_000);
            }
            let feed = whole.now() - t0;
            let depth = crate::painted_depth(top);
            deepest = deepest.max(depth);
            peak = peak.max(crate::stack_below(top) + depth);
            match c {
                Some(c) => {
                    status |= c.status.bits();
                    if kind == 0 {
                        let _ = writeln!(out, "tick {t} {}", c.tick_cost);
                    }
                    let _ = writeln!(out, "frame {name} {t} {} {feed}", c.tick_cost);
                }
                None => ok = false,
            }
        }
    }
    let worst = search(image, state, scratch, (img, payload, frame), &mut out);
    ok &= worst.is_some();
    if let Some((insns, c)) = worst {
        let _ = writeln!(
            out,
            "search_worst {insns} {} {} {} {} {} {} {} {} {} {}",
            c.base[0],
            c.base[1],
            c.base[2],
            c.rect[0],
            c.rect[1],
            c.rect[2],
            c.rect[3],
            c.fill[0],
            c.fill[1],
            c.fill[2]
        );
    }
    let _ = writeln!(out, "stack_feed {deepest}");
    let _ = writeln!(out, "stack_peak {peak}");
    let _ = writeln!(
        out,
        "firmware_struct {}",
        core::mem::size_of::<Firmware<StepPolicy>>()
    );
    {
        let mut fw = boot_model_probed(image, state, scratch, LayerProbe::new());
        let mut meter = InsnMeter::new();
        let mut before = [0u64; meter::ACTS];
        for t in 1..=n {
            let len = observation(0, t, img, payload, frame);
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
