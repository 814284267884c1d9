//! The a3rnn firmware as a bare-metal Cortex-M7 binary for QEMU's
//! `mps2-an500`. All control logic is `a3rnn_firmware_sim`'s — the same
//! `boot_model` and `Firmware::feed` as the host `firmware-sim` process; this
//! crate is only the I/O shim (semihosting) and the meter (guest instructions).
//!
//! Run by QEMU (`host_tools::link`, `Target::QemuM7`):
//! `qemu-system-arm -machine mps2-an500 -cpu cortex-m7 -nographic -serial none
//! -monitor none -icount shift=0 -semihosting-config enable=on,target=native,arg=firmware-m7[,arg=…]
//! -kernel firmware-m7 -device loader,file=flash.bin,addr=0x00200000`.
//! The flash image (`a3 flash`) sits in the model partition at 0x00200000
//! (`memory.x`); link bytes come on QEMU's stdin and go to its stdout.
//!
//! Arguments (semihosting command line):
//! - none: serve the link running the model (`tick_cost` = guest instructions);
//! - `--hold`: serve the link with `HoldPolicy` (the link's own tests);
//! - `--layers`: serve the link with a probe, printing each tick's
//!   instructions per activation point on stderr (`layer NAME INSNS`);
//! - `--bench N`: no link; run N ticks of synthetic frames through the same
//!   `Firmware::feed`, then N again with the probe, and print the figures of
//!   `budget/m7.toml` on stdout (see `bench`).
//!
//! The binary (`src/main.rs`) is the entry and the panic handler around
//! [`run`]; `examples/panic_free.rs` is the same firmware with the link-time
//! panic-free proof's handler.
//!
//! On end of input it prints the stack high water (stack painting) on stderr
//! and exits 0.
#![no_std]

mod bench;
pub mod meter;
pub mod semi;

use a3rnn_firmware_sim::firmware::{Firmware, HoldPolicy, Policy};
use a3rnn_firmware_sim::model::{boot_model, boot_model_probed, StepPolicy};
use a3rnn_runtime::blob::Act;
use a3rnn_runtime::config::cap;
use a3rnn_runtime::step::{step, Observation, Plan, Scratch, State, FRAME_BYTES};
use core::mem::MaybeUninit;
use meter::{InsnMeter, LayerProbe};

/// The recurrent state and the activation arena: statics, zero-initialised
/// in `.bss` (never built on the stack).
static mut STATE: MaybeUninit<State> = MaybeUninit::zeroed();
static mut SCRATCH: MaybeUninit<Scratch> = MaybeUninit::zeroed();
/// The receive chunk of the link.
static mut RX: [u8; 16 * 1024] = [0; 16 * 1024];
/// `--bench`'s observation image and frame encoding buffers (`.uninit`:
/// never zeroed at reset; bench writes them before reading).
#[link_section = ".uninit.bench"]
static mut BENCH: MaybeUninit<[[u8; 16 * 1024]; 2]> = MaybeUninit::uninit();

extern "C" {
    static _model_start: u8;
    static _model_len: u8;
    static _stack_start: u32;
    static _stack_end: u32;
    static __sdata: u32;
}

/// The model partition (the flash image QEMU loaded), read in place.
fn model_partition() -> &'static [u8] {
    // SAFETY: the linker script places `_model_start` at the 2 MiB model
    // partition (`memory.x`, 16-byte aligned) and `_model_len` is its length
    // as a symbol address; the memory is mapped on mps2-an500, nothing writes
    // it while the firmware runs, and every byte pattern is a valid u8.
    unsafe {
        let start = core::ptr::addr_of!(_model_start);
        let len = core::ptr::addr_of!(_model_len) as usize;
        core::slice::from_raw_parts(start, len)
    }
}

/// Bytes of RAM the statics take (`.data`, `.bss`, `.uninit`: from the start
/// of RAM to where the stack's region begins), less `--bench`'s own buffers.
fn statics_bytes() -> usize {
    core::ptr::addr_of!(_stack_end) as usize
        - core::ptr::addr_of!(__sdata) as usize
        - core::mem::size_of::<[[u8; 16 * 1024]; 2]>()
}

/// Deepest stack use since reset: cortex-m-rt painted the stack region with
/// `STACK_PAINT_VALUE` (feature `paint-stack`); count from the top down to
/// the lowest word that is no longer paint.
fn stack_high_water() -> usize {
    core::ptr::addr_of!(_stack_start) as usize - lowest_used()
}

/// The lowest stack word that is no longer paint.
fn lowest_used() -> usize {
    let lo = core::ptr::addr_of!(_stack_end) as usize;
    let hi = core::ptr::addr_of!(_stack_start) as usize;
    let mut a = lo;
    while a < hi {
        // SAFETY: `a` is a word-aligned address inside the stack region
        // [_stack_end, _stack_start) of RAM; reading it races with nothing
        // (one thread), and the words below SP are plain memory.
        let w = unsafe { core::ptr::read_volatile(a as *const u32) };
        if w != cortex_m_rt::STACK_PAINT_VALUE {
            break;
        }
        a += 4;
    }
    a
}

/// `&'static mut` to the state and the arena; called once, from `main`.
fn statics() -> (&'static mut State, &'static mut Scratch) {
    // SAFETY: `main` calls this once and never returns, so these are the only
    // references ever made to STATE and SCRATCH; both are plain integer
    // arrays and counters, for which all-zero bytes are a valid value.
    unsafe {
        (
            (*core::ptr::addr_of_mut!(STATE)).assume_init_mut(),
            (*core::ptr::addr_of_mut!(SCRATCH)).assume_init_mut(),
        )
    }
}

fn rx_buffer() -> &'static mut [u8] {
    // SAFETY: called once, from `main` (never returns): the only reference.
    unsafe { &mut *core::ptr::addr_of_mut!(RX) }
}

fn bench_buffers() -> &'static mut [[u8; 16 * 1024]; 2] {
    // SAFETY: called once, from `main` (never returns): the only reference;
    // zeroed here, so no uninitialised byte is ever read.
    unsafe {
        let b = &mut *core::ptr::addr_of_mut!(BENCH);
        core::ptr::write_bytes(b.as_mut_ptr(), 0, 1);
        b.assume_init_mut()
    }
}

/// Paint the stack region below the current stack pointer (less a margin for
/// this function's own frame); the stack pointer of the caller's frame.
#[inline(never)]
pub fn paint_below_sp() -> usize {
    let sp = cortex_m::register::msp::read() as usize;
    let lo = core::ptr::addr_of!(_stack_end) as usize;
    let mut a = lo;
    while a + 64 < sp {
        // SAFETY: `a` is word-aligned and inside [_stack_end, sp − 64): stack
        // memory below every live frame (one thread, no interrupt handlers),
        // which nothing reads before writing.
        unsafe { core::ptr::write_volatile(a as *mut u32, cortex_m_rt::STACK_PAINT_VALUE) };
        a += 4;
    }
    sp
}

/// Bytes of stack in use above `sp` (from the stack's top down to it): the
/// frames of `sp`'s caller and everything that called it.
pub fn stack_below(sp: usize) -> usize {
    (core::ptr::addr_of!(_stack_start) as usize).saturating_sub(sp)
}

/// Bytes of stack used below `top` since [`paint_below_sp`] painted it.
pub fn painted_depth(top: usize) -> usize {
    top.saturating_sub(lowest_used())
}

/// Writes `args` to a semihosting handle through a small stack buffer.
pub struct Out(pub semi::Handle);

impl core::fmt::Write for Out {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        if semi::write(self.0, s.as_bytes()) {
            Ok(())
        } else {
            Err(core::fmt::Error)
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Mode {
    Serve,
    Hold,
    Layers,
    Bench(u32),
}

fn parse_args(line: &[u8]) -> Option<Mode> {
    let mut words = line.split(|&b| b == b' ').filter(|w| !w.is_empty()).skip(1);
    let mode = match words.next() {
        None => Mode::Serve,
        Some(b"--hold") => Mode::Hold,
        Some(b"--layers") => Mode::Layers,
        Some(b"--bench") => {
            let n = words.next()?;
            let mut v = 0u32;
            for &d in n {
                if !d.is_ascii_digit() {
                    return None;
                }
                v = v.checked_mul(10)?.checked_add(u32::from(d - b'0'))?;
            }
            Mode::Bench(v)
        }
        Some(_) => return None,
    };
    words.next().is_none().then_some(mode)
}

/// The firmware: set up the meter and the semihosting handles, parse the
/// arguments, boot, serve (or bench). Call once, from the reset entry.
pub fn run() -> ! {
    let cp = cortex_m::Peripherals::take();
    let Some(cp) = cp else { semi::exit(70) };
    meter::start(cp.SYST);
    let (Some(stdin), Some(stdout), Some(stderr)) = (
        semi::open(b":tt\0", 0),
        semi::open(b":tt\0", 4),
        semi::open(b":tt\0", 8),
    ) else {
        semi::exit(71)
    };
    let mut err = Out(stderr);
    let mut line = [0u8; 256];
    let Some(mode) = parse_args(semi::cmdline(&mut line)) else {
        let _ = semi::write(
            stderr,
            b"usage: firmware-m7 [--hold | --layers | --bench N] (semihosting arguments)\n",
        );
        semi::exit(64)
    };
    let image = model_partition();
    let (state, scratch) = statics();
    match mode {
        Mode::Bench(n) => {
            let [a, b] = bench_buffers();
            bench::run(image, state, scratch, n, Out(stdout), (a, b, rx_buffer()))
        }
        Mode::Hold => {
            let fw = Firmware::boot(a3rnn_firmware_sim::boot(image), |_| Ok(HoldPolicy));
            serve(fw, stdin, stdout, &mut err, |_, _| {})
        }
        Mode::Serve => {
            let fw: Firmware<StepPolicy> = boot_model(image, state, scratch);
            serve(fw, stdin, stdout, &mut err, |_, _| {})
        }
        Mode::Layers => {
            let fw = boot_model_probed(image, state, scratch, LayerProbe::new());
            let mut seen = [0u64; meter::ACTS];
            let mut ticks = 0;
            serve(fw, stdin, stdout, &mut err, |fw, err| {
                let Some(p) = fw.policy().map(|p| p.probe()) else {
                    return;
                };
                if p.ticks != ticks {
                    ticks = p.ticks;
                    print_layers(err, ticks, &p.insns, &mut seen);
                }
            })
        }
    }
}

/// The step alone, for `examples/panic_free_step.rs` (the link-time proof
/// that boot's checks, `Plan::new` and `step` have no panic path): boot the
/// flashed model (flash image, blob, `Plan::new`; exit 65 if refused), then
/// for each observation on stdin — the image ([`FRAME_BYTES`]), then the
/// joints as [`cap::JOINTS`] little-endian `i32` — run [`step`] and write the
/// command's joints (little-endian `i32`), status and saturations (`u32`) on
/// stdout; exit 0 at end of input. Call once, from the reset entry.
pub fn run_step() -> ! {
    let (Some(stdin), Some(stdout)) = (semi::open(b":tt\0", 0), semi::open(b":tt\0", 4)) else {
        semi::exit(71)
    };
    let a3rnn_firmware_sim::Boot::Ready(controller) = a3rnn_firmware_sim::boot(model_partition())
    else {
        semi::exit(65)
    };
    let Ok(plan) = Plan::new(controller.blob()) else {
        semi::exit(65)
    };
    let (state, scratch) = statics();
    let (image, rest) = rx_buffer().split_at_mut(FRAME_BYTES);
    let (raw_joints, _) = rest.split_at_mut(4 * cap::JOINTS);
    loop {
        if !read_exact(stdin, image) || !read_exact(stdin, raw_joints) {
            semi::exit(0)
        }
        let mut joints = [0i32; cap::JOINTS];
        for (j, b) in joints.iter_mut().zip(raw_joints.chunks_exact(4)) {
            *j = i32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
        let cmd = step(&plan, state, scratch, &Observation { image, joints });
        let mut out = [0u8; 4 * cap::JOINTS + 8];
        let words = cmd.joints.iter().map(|&j| j as u32);
        let words = words.chain([u32::from(cmd.status), cmd.saturations]);
        for (o, w) in out.chunks_exact_mut(4).zip(words) {
            o.copy_from_slice(&w.to_le_bytes());
        }
        if !semi::write(stdout, &out) {
            semi::exit(74)
        }
    }
}

/// Fill `buf` from `h`; false at end of input.
fn read_exact(h: semi::Handle, buf: &mut [u8]) -> bool {
    let mut got = 0;
    while let Some(rest) = buf.get_mut(got..).filter(|r| !r.is_empty()) {
        let n = semi::read(h, rest);
        if n == 0 {
            return false;
        }
        got += n;
    }
    true
}

/// Each activation's instructions since the last call (`seen`), one line each.
fn print_layers(
    err: &mut Out,
    tick: u32,
    insns: &[u64; meter::ACTS],
    seen: &mut [u64; meter::ACTS],
) {
    use core::fmt::Write;
    for (act, (&now, then)) in Act::ALL.iter().zip(insns.iter().zip(seen.iter_mut())) {
        let d = now.wrapping_sub(*then);
        if d > 0 {
            let _ = writeln!(err, "firmware-m7: tick {tick} layer {} {d}", act.name());
        }
        *then = now;
    }
}

/// Serve the link until stdin closes: read what came, feed it to the
/// firmware, write each answer; `after` runs after each chunk.
fn serve<P: Policy>(
    mut fw: Firmware<P>,
    stdin: semi::Handle,
    stdout: semi::Handle,
    err: &mut Out,
    mut after: impl FnMut(&Firmware<P>, &mut Out),
) -> ! {
    use core::fmt::Write;
    match &fw.hello().boot {
        a3rnn_firmware_sim::link::BootStatus::Ready {
            blob_len, blob_crc, ..
        } => {
            let _ = writeln!(
                err,
                "firmware-m7: boot: ready: blob {blob_len} bytes, crc {blob_crc:08x}"
            );
        }
        a3rnn_firmware_sim::link::BootStatus::Safe { reason } => {
            let _ = writeln!(err, "firmware-m7: boot: safe mode: {reason}");
        }
    }
    let mut meter = InsnMeter::new();
    let buf = rx_buffer();
    let mut write_failed = false;
    loop {
        let n = semi::read(stdin, buf);
        if n == 0 {
            let _ = writeln!(
                err,
                "firmware-m7: end of input; stack high water {} bytes, statics {} bytes",
                stack_high_water(),
                statics_bytes()
            );
            semi::exit(0);
        }
        fw.feed(
            buf.get(..n).unwrap_or(&[]),
            &mut meter,
            &mut |frame: &[u8]| {
                if !write_failed && !semi::write(stdout, frame) {
                    write_failed = true;
                }
            },
        );
        if write_failed {
            let _ = writeln!(err, "firmware-m7: writing the link failed");
            semi::exit(74);
        }
        after(&fw, err);
    }
}
