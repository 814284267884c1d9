//! Fault injection between host and firmware.
//!
//! One seeded schedule of link faults — frames corrupted by bit flips,
//! dropped, duplicated, reordered, truncated, delayed past the watchdog,
//! garbage and oversized junk between frames, a valid envelope with a second
//! one spliced into its frame — runs twice: against the
//! `Firmware` logic in-process (with a deterministic policy that tries to jump
//! far), and through the real `firmware-sim` process with the host link client.
//! A model of the documented rules (which frame lands in which counter, when
//! the watchdog trips) predicts the counters; the test asserts that
//! - no command outside the joint limits or the per-tick change went out,
//! - the firmware's counters equal what was injected,
//! - every clean observation and every poll was answered (it kept answering).
//!
//! Bits flipped in the flash image: every header bit and a sample of blob bits
//! are refused at boot with a reason, and the refused firmware answers in safe mode.
//! The figures are printed (`cargo test -p a3rnn-tests --test link_faults -- --nocapture`).
use a3rnn_data::blob_writer::{synthetic_spec, write_blob, AlignedBlob};
use a3rnn_firmware_sim::firmware::{CostMeter, Firmware, Policy, PolicyOut};
use a3rnn_firmware_sim::flash::{self, FLASH_SIZE, HEADER_LEN};
use a3rnn_firmware_sim::link::{
    self, Command, Dir, Event, Faults, FrameReader, FwMsg, HostMsg, Status, ARM_JOINTS,
    FW_FRAME_MAX, GRIPPER_ONE, HOST_FRAME_MAX, HOST_PAYLOAD_MAX, IMAGE_BYTES, JOINTS,
};
use a3rnn_firmware_sim::safety::{self, is_safe_step, MAX_STEP_URAD, WATCHDOG_SLOTS};
use a3rnn_firmware_sim::{boot, BootError, BootReport, Mode};
use a3rnn_loop::link::{FirmwareLink, LinkOptions};
use a3rnn_runtime::config::ModelConfig;
use a3rnn_tests::firmware_binary;
use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::time::Duration;

/// xorshift64*: a seeded, dependency-free generator for the schedule.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
    fn range(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.next() % (hi - lo + 1) as u64) as i64
    }
}

// ---- transports: in-process Firmware, or the real process ----

trait Transport {
    fn send(&mut self, bytes: &[u8]);
    /// The next `n` answers (fails the test if they do not come).
    fn recv(&mut self, n: usize) -> Vec<(u32, FwMsg)>;
    /// Answers beyond those expected (must be none).
    fn extra(&mut self) -> usize;
}

/// Swings each joint around a home pose in steps of at most 0.2 rad (within
/// the rate limit), and for 25 ticks in every 100
/// asks for the far end of every joint's range (the limit clamp bites once
/// the rate-limited targets get there; the rate clamp bites on the way out
/// and back).
struct Jumpy {
    ticks: u32,
}

const HOME: [i32; ARM_JOINTS] = [0, 0, 0, -1_500_000, 0, 1_500_000, 700_000];

impl Policy for Jumpy {
    fn reset(&mut self) {
        self.ticks = 0;
    }
    fn tick(&mut self, image: &[u8], _joints: &[i32; JOINTS]) -> PolicyOut {
        self.ticks += 1;
        let mut t = [0i32; ARM_JOINTS];
        for (j, v) in t.iter_mut().enumerate() {
            // A triangle wave, −6 … 6 in steps of 1, plus 0 or 1 from the image.
            let p = (self.ticks as i32 + j as i32 * 5) % 24;
            let k = (if p < 12 { p } else { 24 - p }) - 6 + i32::from(image[j] % 2);
            *v = HOME[j] + k * 100_000;
            if (self.ticks / 25) % 4 == 3 {
                *v = if j % 2 == 0 { i32::MAX } else { i32::MIN };
            }
        }
        PolicyOut {
            joint_targets: t,
            gripper_closed: self.ticks.is_multiple_of(3),
            td_points: [(1, 2), (3, 4), (5, 6), (7, 8)],
            n_td: 4,
            saturations: u32::from(self.ticks.is_multiple_of(5)),
            ..PolicyOut::default()
        }
    }
}

/// Every reading 1000 more than the last: each policy call costs exactly 1000.
struct StepMeter(u64);

impl CostMeter for StepMeter {
    fn now(&mut self) -> u64 {
        self.0 += 1000;
        self.0
    }
}

struct InProcess {
    fw: Box<Firmware<Jumpy>>,
    meter: StepMeter,
    queue: VecDeque<(u32, FwMsg)>,
}

fn decode_frames(bytes: &[u8], into: &mut VecDeque<(u32, FwMsg)>) {
    let mut r = FrameReader::<FW_FRAME_MAX>::new(Dir::FwToHost);
    let mut rest = bytes;
    while !rest.is_empty() {
        let (ev, r2) = r.next(rest);
        rest = r2;
        match ev {
            Some(Event::Frame(f)) => into.push_back((f.tick, link::decode_fw(f.payload).unwrap())),
            Some(Event::Rejected(j)) => panic!("the firmware sent a bad frame: {j:?}"),
            None => {}
        }
    }
}

impl Transport for InProcess {
    fn send(&mut self, bytes: &[u8]) {
        let q = &mut self.queue;
        self.fw
            .feed(bytes, &mut self.meter, &mut |f: &[u8]| decode_frames(f, q));
    }
    fn recv(&mut self, n: usize) -> Vec<(u32, FwMsg)> {
        assert!(
            self.queue.len() >= n,
            "expected {n} answers, got {}",
            self.queue.len()
        );
        let v: Vec<_> = self.queue.drain(..n).collect();
        // In-process the answers are synchronous: nothing else may be pending.
        assert!(
            self.queue.is_empty(),
            "unexpected answers: {:?}",
            self.queue
        );
        v
    }
    fn extra(&mut self) -> usize {
        self.queue.len()
    }
}

struct Process(FirmwareLink);

impl Transport for Process {
    fn send(&mut self, bytes: &[u8]) {
        self.0.send_raw(bytes, "injected bytes").unwrap();
    }
    fn recv(&mut self, n: usize) -> Vec<(u32, FwMsg)> {
        (0..n)
            .map(|i| {
                self.0
                    .try_recv(Duration::from_secs(20))
                    .unwrap()
                    .unwrap_or_else(|| panic!("answer {} of {n} did not come", i + 1))
            })
            .collect()
    }
    fn extra(&mut self) -> usize {
        let mut n = 0;
        while let Ok(Some(_)) = self.0.try_recv(Duration::from_millis(300)) {
            n += 1;
        }
        n
    }
}

// ---- the model of the documented rules ----

#[derive(Default)]
struct Model {
    f: Faults,
    /// Rejected frames that are corrupt (crc + decode + oversize + version + malformed).
    corrupt: u32,
    slots: u32,
    has_cmd: bool,
}

impl Model {
    fn slot(&mut self) {
        self.slots += 1;
        if self.slots == WATCHDOG_SLOTS && self.has_cmd {
            self.f.watchdog_trips += 1;
        }
    }
    fn corrupt(&mut self, n: u32) {
        for _ in 0..n {
            self.corrupt += 1;
            self.slot();
        }
    }
    fn accepted_obs(&mut self) {
        self.f.accepted += 1;
        self.slots = 0;
        self.has_cmd = true;
    }
    fn poll(&mut self) {
        self.f.accepted += 1;
        self.f.polls += 1;
        self.slot();
    }
    fn holding(&self) -> bool {
        self.slots >= WATCHDOG_SLOTS && self.has_cmd
    }
}

/// Non-empty runs between zeros: how many frames the firmware sees in `bytes`
/// (the last run is closed by the next frame's leading zero).
fn segments(bytes: &[u8]) -> u32 {
    bytes.split(|&b| b == 0).filter(|s| !s.is_empty()).count() as u32
}

#[derive(Default, Debug)]
struct Injected {
    clean: u32,
    bit_flipped: u32,
    flipped_bits: u32,
    dropped: u32,
    duplicated: u32,
    reordered: u32,
    truncated: u32,
    delayed: u32,
    garbage_bursts: u32,
    garbage_bytes: u32,
    oversized: u32,
    malformed: u32,
    spliced: u32,
    resets: u32,
    polls: u32,
}

#[derive(Default, Debug)]
struct Seen {
    commands: u32,
    poll_replies: u32,
    holds: u32,
    clamped: u32,
    rate_clamped: u32,
    limit_clamped: u32,
    max_step_urad: i64,
    costs: Vec<u64>,
}

struct Host<T: Transport> {
    t: T,
    rng: Rng,
    m: Model,
    inj: Injected,
    seen: Seen,
    /// Targets of the last command since reset (the rate limit's reference).
    last_targets: Option<[i32; ARM_JOINTS]>,
    /// The arm: follows the commands, with noise and occasional knocks.
    arm: [i32; JOINTS],
    image: Vec<u8>,
    sent_joints: BTreeMap<u32, [i32; JOINTS]>,
    scratch: Vec<u8>,
    out: Vec<u8>,
    in_process: bool,
}

impl<T: Transport> Host<T> {
    fn new(t: T, seed: u64, in_process: bool) -> Self {
        Host {
            t,
            rng: Rng(seed),
            m: Model::default(),
            inj: Injected::default(),
            seen: Seen::default(),
            last_targets: None,
            arm: [0, 0, 0, -1_500_000, 0, 1_500_000, 700_000, 0],
            image: vec![0; IMAGE_BYTES],
            sent_joints: BTreeMap::new(),
            scratch: vec![0; HOST_PAYLOAD_MAX],
            out: vec![0; HOST_FRAME_MAX],
            in_process,
        }
    }

    fn frame(&mut self, tick: u32, msg: &HostMsg<'_>) -> Vec<u8> {
        link::encode(Dir::HostToFw, tick, msg, &mut self.scratch, &mut self.out)
            .unwrap()
            .to_vec()
    }

    fn obs_frame(&mut self, tick: u32) -> Vec<u8> {
        for j in 0..ARM_JOINTS {
            self.arm[j] += self.rng.range(-3000, 3000) as i32;
            if self.rng.below(40) == 0 {
                // A knock: the arm is suddenly far from the last command.
                self.arm[j] += self.rng.range(-600_000, 600_000) as i32;
            }
        }
        self.arm[7] = if self.rng.below(2) == 0 {
            0
        } else {
            GRIPPER_ONE
        };
        for b in self.image.iter_mut().take(64) {
            *b = self.rng.next() as u8;
        }
        self.sent_joints.insert(tick, self.arm);
        let image = std::mem::take(&mut self.image);
        let f = self.frame(
            tick,
            &HostMsg::Observation {
                image: &image,
                joints: self.arm,
            },
        );
        self.image = image;
        f
    }

    /// Check one command against the safety rules and the model.
    fn check_command(&mut self, c: &Command, poll: bool) {
        let reference = match self.last_targets {
            Some(t) => t,
            None => {
                let j = self.sent_joints[&c.tick];
                let mut a = [0; ARM_JOINTS];
                a.copy_from_slice(&j[..ARM_JOINTS]);
                safety::within_limits(&a)
            }
        };
        assert!(
            is_safe_step(&c.joint_targets, &reference),
            "unsafe command {:?} after {:?}",
            c.joint_targets,
            reference
        );
        for (q, r) in c.joint_targets.iter().zip(&reference) {
            let d = (i64::from(*q) - i64::from(*r)).abs();
            self.seen.max_step_urad = self.seen.max_step_urad.max(d);
        }
        assert_eq!(c.status.contains(Status::POLL_REPLY), poll);
        if poll {
            self.seen.poll_replies += 1;
            assert_eq!(
                Some(c.joint_targets),
                self.last_targets,
                "a poll repeats the last command"
            );
            assert_eq!(c.status.contains(Status::WATCHDOG_HOLD), self.m.holding());
            if self.m.holding() {
                self.seen.holds += 1;
            }
            assert_eq!(c.tick_cost, 0);
        } else {
            self.seen.commands += 1;
            assert!(!c.status.contains(Status::WATCHDOG_HOLD));
            if c.status.intersects(Status::CLAMPED) {
                self.seen.clamped += 1;
            }
            if c.status.contains(Status::CLAMPED_RATE) {
                self.seen.rate_clamped += 1;
            }
            if c.status.contains(Status::CLAMPED_LIMIT) {
                self.seen.limit_clamped += 1;
            }
            self.seen.costs.push(c.tick_cost);
            if self.in_process {
                assert_eq!(
                    c.tick_cost, 1000,
                    "the meter is read around the policy call"
                );
            }
        }
        self.last_targets = Some(c.joint_targets);
        // The arm follows the command.
        self.arm[..ARM_JOINTS].copy_from_slice(&c.joint_targets);
        // Counters the model predicts exactly, at every command.
        assert_eq!(c.faults.accepted, self.m.f.accepted);
        assert_eq!(c.faults.duplicate, self.m.f.duplicate);
        assert_eq!(c.faults.stale, self.m.f.stale);
        assert_eq!(c.faults.polls, self.m.f.polls);
        assert_eq!(c.faults.watchdog_trips, self.m.f.watchdog_trips);
        assert_eq!(c.faults.oversize, self.m.f.oversize);
        assert_eq!(c.faults.malformed, self.m.f.malformed);
        let corrupt = c.faults.crc
            + c.faults.decode
            + c.faults.oversize
            + c.faults.version
            + c.faults.malformed;
        assert_eq!(corrupt, self.m.corrupt);
        assert_eq!(c.faults.clamped, self.seen.clamped);
    }

    /// Expect exactly one command for `tick`.
    fn expect_command(&mut self, tick: u32) {
        let got = self.t.recv(1);
        match &got[0] {
            (t, FwMsg::Command(c)) if *t == tick && c.tick == tick => {
                let c = *c;
                self.check_command(&c, false)
            }
            other => panic!("tick {tick}: expected its command, got {other:?}"),
        }
    }

    fn poll(&mut self) {
        self.inj.polls += 1;
        let f = self.frame(0, &HostMsg::Poll);
        self.t.send(&f);
        self.m.poll();
        let got = self.t.recv(1);
        match &got[0] {
            (_, FwMsg::Command(c)) => {
                assert!(self.m.has_cmd);
                let c = *c;
                self.check_command(&c, true)
            }
            (_, FwMsg::HelloReport(h)) => {
                assert!(
                    !self.m.has_cmd,
                    "a poll after a command answers the command"
                );
                assert_eq!(h.faults.accepted, self.m.f.accepted);
            }
        }
    }

    fn clean(&mut self, tick: u32) {
        let f = self.obs_frame(tick);
        self.t.send(&f);
        self.m.accepted_obs();
        self.expect_command(tick);
    }

    fn reset(&mut self) {
        self.inj.resets += 1;
        let f = self.frame(0, &HostMsg::Reset);
        self.t.send(&f);
        self.m.f.accepted += 1;
        self.m.slots = 0;
        self.m.has_cmd = false;
        self.last_targets = None;
        match &self.t.recv(1)[0] {
            (_, FwMsg::HelloReport(h)) => assert_eq!(h.faults.accepted, self.m.f.accepted),
            other => panic!("reset answered with {other:?}"),
        }
    }

    /// Run `ticks` ticks of the schedule; returns the next tick number.
    fn run(&mut self, ticks: u32) {
        let mut tick = 1u32;
        let mut episode_start = 1u32;
        while tick <= ticks {
            if tick - episode_start >= 150 {
                self.reset();
                episode_start = tick;
                // Tick numbers go on increasing across episodes (either is allowed).
            }
            match self.rng.below(20) {
                0 => {
                    // Bit flips inside the frame body (the delimiters stay).
                    self.inj.bit_flipped += 1;
                    let mut f = self.obs_frame(tick);
                    let n = 1 + self.rng.below(3);
                    for _ in 0..n {
                        let at = 1 + self.rng.below(f.len() as u64 - 2) as usize;
                        f[at] ^= 1 << self.rng.below(8);
                        self.inj.flipped_bits += 1;
                    }
                    self.t.send(&f);
                    self.m.corrupt(segments(&f));
                    self.poll();
                }
                1 => {
                    self.inj.dropped += 1;
                    let _ = self.obs_frame(tick);
                    self.poll();
                }
                2 => {
                    self.inj.duplicated += 1;
                    let f = self.obs_frame(tick);
                    self.t.send(&f);
                    self.m.accepted_obs();
                    self.expect_command(tick);
                    self.t.send(&f);
                    self.m.f.duplicate += 1;
                    self.m.slot();
                }
                3 if tick < ticks => {
                    // t+1 overtakes t: t arrives stale.
                    self.inj.reordered += 1;
                    let a = self.obs_frame(tick);
                    let b = self.obs_frame(tick + 1);
                    self.t.send(&b);
                    self.m.accepted_obs();
                    self.expect_command(tick + 1);
                    self.t.send(&a);
                    self.m.f.stale += 1;
                    self.m.slot();
                    tick += 1;
                }
                4 => {
                    // Cut short: the next frame's leading zero ends it.
                    self.inj.truncated += 1;
                    let f = self.obs_frame(tick);
                    let keep = 2 + self.rng.below(f.len() as u64 - 3) as usize;
                    self.t.send(&f[..keep]);
                    self.m.corrupt(segments(&f[..keep]));
                    self.poll();
                }
                5 => {
                    // Delayed past the watchdog: the host polls K times first.
                    self.inj.delayed += 1;
                    for _ in 0..WATCHDOG_SLOTS {
                        self.poll();
                    }
                    self.clean(tick);
                }
                6 => {
                    self.inj.garbage_bursts += 1;
                    let n = 1 + self.rng.below(400) as usize;
                    let g: Vec<u8> = (0..n)
                        .map(|_| {
                            if self.rng.below(50) == 0 {
                                0
                            } else {
                                self.rng.next() as u8
                            }
                        })
                        .collect();
                    self.inj.garbage_bytes += n as u32;
                    self.t.send(&g);
                    self.m.corrupt(segments(&g));
                    self.clean(tick);
                }
                7 if self.rng.below(4) == 0 => {
                    self.inj.oversized += 1;
                    let junk = vec![0x5Au8; HOST_FRAME_MAX + 5000];
                    self.t.send(&junk);
                    self.m.f.oversize += 1;
                    self.m.corrupt(1);
                    self.clean(tick);
                }
                8 if self.rng.below(3) == 0 => {
                    // CRC right, message wrong: an image of the wrong size.
                    self.inj.malformed += 1;
                    let short = vec![1u8; 1 + self.rng.below(IMAGE_BYTES as u64 - 1) as usize];
                    let f = self.frame(
                        tick,
                        &HostMsg::Observation {
                            image: &short,
                            joints: self.arm,
                        },
                    );
                    self.t.send(&f);
                    self.m.f.malformed += 1;
                    self.m.corrupt(1);
                    self.clean(tick);
                }
                9 if self.rng.below(3) == 0 => {
                    // A valid observation envelope with a second envelope
                    // after it in the same frame: the envelope must fill its
                    // frame, so the whole frame is one malformed frame and
                    // neither message is answered.
                    self.inj.spliced += 1;
                    let a = self.obs_frame(tick);
                    let b = self.frame(0, &HostMsg::Hello);
                    let mut decoded = Vec::new();
                    for f in [a, b] {
                        let mut body = f[1..].to_vec();
                        let n = link::cobs_decode_in_place(&mut body).unwrap();
                        decoded.extend_from_slice(&body[..n]);
                    }
                    let mut f = vec![0u8; decoded.len() + decoded.len() / 254 + 3];
                    let n = link::cobs_encode(&[&decoded], &mut f[1..]).unwrap();
                    f.truncate(1 + n);
                    self.t.send(&f);
                    self.m.f.malformed += 1;
                    self.m.corrupt(1);
                    self.clean(tick);
                }
                _ => {
                    self.inj.clean += 1;
                    self.clean(tick);
                }
            }
            tick += 1;
        }
        // Final counters: a hello, then nothing else pending.
        let f = self.frame(0, &HostMsg::Hello);
        self.t.send(&f);
        self.m.f.accepted += 1;
        self.m.slot();
        let got = self.t.recv(1);
        let FwMsg::HelloReport(h) = &got[0].1 else {
            panic!("hello answered with {:?}", got[0]);
        };
        let f = h.faults;
        assert_eq!(f.accepted, self.m.f.accepted);
        assert_eq!(f.duplicate, self.m.f.duplicate);
        assert_eq!(f.stale, self.m.f.stale);
        assert_eq!(f.polls, self.m.f.polls);
        assert_eq!(f.watchdog_trips, self.m.f.watchdog_trips);
        assert_eq!(f.oversize, self.m.f.oversize);
        assert_eq!(
            f.crc + f.decode + f.oversize + f.version + f.malformed,
            self.m.corrupt
        );
        assert_eq!(f.clamped, self.seen.clamped);
        assert_eq!(self.t.extra(), 0, "answers nobody asked for");
        self.report(&f);
    }

    fn report(&self, f: &Faults) {
        let who = if self.in_process {
            "in-process Firmware"
        } else {
            "firmware-sim process"
        };
        eprintln!("== link faults, {who}");
        eprintln!("injected: {:?}", self.inj);
        eprintln!(
            "answered: {} commands ({} clamped: {} rate, {} limit; largest step {} µrad ≤ {}), {} poll replies ({} with WATCHDOG_HOLD)",
            self.seen.commands,
            self.seen.clamped,
            self.seen.rate_clamped,
            self.seen.limit_clamped,
            self.seen.max_step_urad,
            MAX_STEP_URAD,
            self.seen.poll_replies,
            self.seen.holds
        );
        eprintln!(
            "firmware counters: accepted {}, crc {}, decode {}, oversize {}, version {}, malformed {}, duplicate {}, stale {}, polls {}, watchdog trips {}, clamped {}, saturated {}",
            f.accepted, f.crc, f.decode, f.oversize, f.version, f.malformed, f.duplicate,
            f.stale, f.polls, f.watchdog_trips, f.clamped, f.saturated
        );
        let mut c = self.seen.costs.clone();
        c.sort_unstable();
        if !c.is_empty() {
            eprintln!(
                "tick cost (policy call, {}): min {} median {} max {}",
                if self.in_process {
                    "meter units"
                } else {
                    "wall ns, HoldPolicy"
                },
                c[0],
                c[c.len() / 2],
                c[c.len() - 1]
            );
        }
    }
}

fn report() -> BootReport {
    BootReport {
        blob_len: 0,
        crc: 0,
        tensors: 0,
        config: ModelConfig::default(),
    }
}

#[test]
fn in_process_firmware_survives_every_injected_fault_and_counts_it() {
    let fw = Box::new(Firmware::ready(&report(), Jumpy { ticks: 0 }));
    let t = InProcess {
        fw,
        meter: StepMeter(0),
        queue: VecDeque::new(),
    };
    let mut host = Host::new(t, 0x00A3_F417, true);
    host.run(3000);
    assert!(host.inj.bit_flipped > 50 && host.inj.delayed > 50 && host.inj.oversized > 5);
    assert!(host.inj.malformed > 5 && host.inj.spliced > 5);
    assert!(host.seen.rate_clamped > 100 && host.seen.limit_clamped > 0);
    assert!(host.m.f.watchdog_trips > 0);
}

// ---- the real process ----

fn image_file(dir: &std::path::Path, name: &str, image: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, image).unwrap();
    p
}

fn valid_image() -> Vec<u8> {
    let blob = write_blob(&synthetic_spec(ModelConfig::default(), 5)).unwrap();
    let mut img = vec![0u8; FLASH_SIZE];
    flash::write_image(&blob, &mut img).unwrap();
    img
}

#[test]
fn the_firmware_process_survives_every_injected_fault_and_counts_it() {
    let dir = tempfile_dir();
    let img = image_file(&dir, "flash.bin", &valid_image());
    let opts = LinkOptions {
        program: Some(firmware_binary()),
        timeout: Duration::from_secs(20),
        // The link's rules against a policy that holds the observation.
        args: vec!["--hold".into()],
        ..LinkOptions::default()
    };
    let mut link = FirmwareLink::spawn(&img, &opts).unwrap();
    let h = link.hello().unwrap();
    assert!(
        a3rnn_loop::link::boot_line(&h).starts_with("ready"),
        "{h:?}"
    );
    let mut host = Host::new(Process(link), 0x5EED_0002, false);
    host.m.f.accepted = 1; // the hello above
    host.m.slot();
    host.run(600);
    let Process(link) = host.t;
    let status = link.close().unwrap();
    assert!(status.success(), "firmware-sim exited with {status}");
    std::fs::remove_dir_all(&dir).ok();
}

fn tempfile_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "a3-link-faults-{}-{:?}",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

// ---- bits flipped in the flash image ----

#[test]
fn every_header_bit_and_sampled_blob_bits_flipped_in_flash_are_refused_with_a_reason() {
    // The image sized to header + blob, so each flipped copy is cheap; the
    // checks are the same as for the 2 MiB image.
    let blob = write_blob(&synthetic_spec(ModelConfig::default(), 5)).unwrap();
    let mut img = vec![0u8; flash::BLOB_OFFSET + blob.len()];
    flash::write_image(&blob, &mut img).unwrap();
    assert_eq!(
        boot(AlignedBlob::from_bytes(&img).bytes()).mode(),
        Mode::Ready
    );
    let mut rng = Rng(0xF1A5_4B17);
    let mut flips: Vec<usize> = (0..HEADER_LEN * 8).collect();
    flips.extend(
        (0..2000).map(|_| flash::BLOB_OFFSET * 8 + rng.below(blob.len() as u64 * 8) as usize),
    );
    let mut reasons: BTreeMap<String, u32> = BTreeMap::new();
    for &bit in &flips {
        img[bit / 8] ^= 1 << (bit % 8);
        let bad = AlignedBlob::from_bytes(&img);
        img[bit / 8] ^= 1 << (bit % 8);
        let b = boot(bad.bytes());
        assert_eq!(b.mode(), Mode::Safe, "flip of bit {bit} booted");
        let e = b.into_result().unwrap_err();
        let text = e.to_string();
        assert!(text.contains("refused at boot"), "{text}");
        let kind = match e {
            BootError::Flash(f) => format!("flash {}", variant_name(&format!("{f:?}"))),
            BootError::Blob(b) => format!("blob {}", variant_name(&format!("{b:?}"))),
            BootError::EmptyFlash => "empty".into(),
            BootError::Plan(p) => format!("plan {p:?}"),
        };
        *reasons.entry(kind).or_default() += 1;
    }
    eprintln!(
        "== flash bit flips: {} flipped ({} header bits, {} blob bits), {} refused; by reason: {:?}",
        flips.len(),
        HEADER_LEN * 8,
        flips.len() - HEADER_LEN * 8,
        reasons.values().sum::<u32>(),
        reasons
    );
    assert_eq!(reasons.values().sum::<u32>() as usize, flips.len());
}

fn variant_name(debug: &str) -> &str {
    debug.split([' ', '{', '(']).next().unwrap_or(debug)
}

#[test]
fn a_flipped_flash_image_boots_the_process_into_safe_mode_which_answers_with_the_reason() {
    let dir = tempfile_dir();
    let good = valid_image();
    let opts = LinkOptions {
        program: Some(firmware_binary()),
        timeout: Duration::from_secs(20),
        // The link's rules against a policy that holds the observation.
        args: vec!["--hold".into()],
        ..LinkOptions::default()
    };
    let mut rng = Rng(0xBAD_F1A5);
    let mut refused = 0;
    for i in 0..8 {
        let mut img = good.clone();
        let bit = if i % 2 == 0 {
            rng.below(HEADER_LEN as u64 * 8) as usize
        } else {
            flash::BLOB_OFFSET * 8 + rng.below(20_000) as usize
        };
        img[bit / 8] ^= 1 << (bit % 8);
        let p = image_file(&dir, &format!("bad{i}.bin"), &img);
        let mut link = FirmwareLink::spawn(&p, &opts).unwrap();
        let h = link.hello().unwrap();
        let line = a3rnn_loop::link::boot_line(&h);
        assert!(line.starts_with("safe mode: "), "{line}");
        assert!(line.contains("refused at boot"), "{line}");
        // Safe mode answers an observation with the observed joints, never the policy.
        let joints = [10, -20, 30, -1_000_000, 50, 1_000_000, 70, GRIPPER_ONE];
        let c = link.observe(1, &vec![0u8; IMAGE_BYTES], &joints).unwrap();
        assert!(c.status.contains(Status::SAFE_MODE));
        assert_eq!(&c.joint_targets[..], &joints[..ARM_JOINTS]);
        assert!(c.gripper_closed);
        assert_eq!(c.tick_cost, 0);
        assert!(link.close().unwrap().success());
        eprintln!("flash bit {bit} flipped → {line}");
        refused += 1;
    }
    assert_eq!(refused, 8);
    std::fs::remove_dir_all(&dir).ok();
}
