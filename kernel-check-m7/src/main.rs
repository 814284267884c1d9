//! The runtime's Cortex-M DSP kernels against its portable kernels, under QEMU
//! (`mps2-an500`, Cortex-M7), bit for bit; then instructions per MAC of both
//! on the model's real shapes.
//!
//! `conv2d_3x3_s8` dispatches to the DSP path on this target; it is compared
//! with `conv2d_3x3_s8_portable` on random shapes (input channels 1..32, odd
//! and even; output channels that are not multiples of the 2-channel block;
//! odd widths; both strides; random zero points; LeakyReLU on and off; weights,
//! biases and multipliers including the extremes) and on the model's shapes,
//! with int8 outputs and with int16 outputs (the BU logits of blob v3: the
//! step's BU group shape, then random shapes). The first mismatch (or a
//! kernel's refusal) prints its case and exits non-zero through semihosting.
//!
//! Cost: run under `-icount shift=0`, one guest instruction is 1 ns of virtual
//! time, and SysTick (on the 25 MHz core clock) counts one tick per 40
//! instructions; the binary checks that factor against a loop of known length.
//! Run by `scripts/test.sh`; by hand:
//! `cargo build --release --target thumbv7em-none-eabihf --manifest-path kernel-check-m7/Cargo.toml`, then
//! `qemu-system-arm -M mps2-an500 -nographic -icount shift=0 -semihosting-config enable=on,target=native -kernel <elf>`.
#![no_std]
#![no_main]

use a3rnn_runtime::fixed::{Requant, LEAKY_SLOPE};
use a3rnn_runtime::kernels::attention_pool_s16::{bu_pool_s16, bu_pool_s16_portable};
use a3rnn_runtime::kernels::conv2d_s8::{conv2d_3x3_s8, conv2d_3x3_s8_portable, Conv2dS8Params};
use a3rnn_runtime::kernels::dense_s16::{dot_s8_s16, dot_s8_s16_portable};
use a3rnn_runtime::kernels::spatial_softmax_s16::MapShape;
use cortex_m::peripheral::{syst::SystClkSource, SYST};
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};

/// Largest buffers of any case: the model's 32×32×32 maps and 32×9×32 weights.
/// (The 64×64×3 image, 12 288, fits in it too.)
const MAX_X: usize = MAX_ACT;
const MAX_ACT: usize = 32 * 32 * 32;
const MAX_W: usize = 32 * 9 * 32;
/// Largest int16 output: the step's BU group, 32×32×4.
const MAX_ACT16: usize = 32 * 32 * 4;
/// Random cases per run (small shapes: the whole run stays a few seconds).
const RANDOM_CASES: u32 = 300;
/// int16-output cases (the first is the step's BU group, 32×32×32 → 4).
const RANDOM_CASES16: u32 = 60;

/// xorshift64*: deterministic, dependency-free.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 32) as u32
    }
    /// Uniform in `lo..=hi`.
    fn range(&mut self, lo: i32, hi: i32) -> i32 {
        lo + (self.next() % (hi - lo + 1) as u32) as i32
    }
    /// An int8 value, a quarter of them at the extremes.
    fn i8(&mut self) -> i8 {
        match self.next() % 8 {
            0 => -128,
            1 => 127,
            _ => self.next() as i8,
        }
    }
    fn requant(&mut self) -> Requant {
        let mult = (1 << 30) + (self.next() >> 2) as i32;
        // Mostly the model's range; sometimes the extremes (all-saturating,
        // all-zero) and the shifts where the conv epilogue changes form
        // (−1: k = 32, the SMMULR form; −2: k = 33, the smallest rounding add).
        let shift = match self.next() % 10 {
            0 => Requant::MAX_SHIFT,
            1 => Requant::MIN_SHIFT,
            2 => -1,
            3 => -2,
            _ => self.range(-20, -4) as i8,
        };
        Requant::new_checked(mult, shift).unwrap_or_default()
    }
}

struct Bufs {
    x: [i8; MAX_X],
    w: [i8; MAX_W],
    b: [i32; 32],
    rq: [Requant; 32],
    want: [i8; MAX_ACT],
    got: [i8; MAX_ACT],
    /// int16 outputs (the BU logits) of up to one BU group, 32×32×4.
    want16: [i16; MAX_ACT16],
    got16: [i16; MAX_ACT16],
    /// 16 maps of 32×32 (bu_pool_s16).
    maps: [i16; 16 * 1024],
}

fn fill(rng: &mut Rng, p: &Conv2dS8Params, k: &mut Bufs) {
    for v in &mut k.x[..p.input_len()] {
        *v = rng.i8();
    }
    for v in &mut k.w[..p.weight_len()] {
        *v = rng.i8();
    }
    for o in 0..p.out_c {
        k.b[o] = match rng.next() % 8 {
            0 => i32::MAX - rng.range(0, 1000),
            1 => i32::MIN + rng.range(0, 1000),
            _ => rng.range(-3_000_000, 3_000_000),
        };
        k.rq[o] = rng.requant();
    }
}

/// A small random conv: up to 11×13 pixels, 1–32 input and 1–19 output
/// channels, the stride alternating with `case`, the output zero point in
/// `zp_out`, LeakyReLU on half of them.
fn random_shape(rng: &mut Rng, case: u32, zp_out: (i32, i32)) -> Conv2dS8Params {
    Conv2dS8Params {
        in_h: rng.range(1, 11) as usize,
        in_w: rng.range(1, 13) as usize,
        in_c: rng.range(1, 32) as usize,
        out_c: rng.range(1, 19) as usize,
        stride: 1 + (case % 2) as usize,
        input_zp: rng.range(-128, 127),
        output_zp: rng.range(zp_out.0, zp_out.1),
        leaky: rng.next().is_multiple_of(2).then_some(LEAKY_SLOPE),
    }
}

/// SysTick counts of `f`: SysTick runs free at its 24-bit reload (started
/// once in `main`), and one call here is far below its 2^24-count wrap.
fn ticks(f: impl FnOnce()) -> u32 {
    let t0 = SYST::get_current();
    f();
    let t1 = SYST::get_current();
    t0.wrapping_sub(t1) & 0x00ff_ffff
}

/// Run both kernels on the case in `k`; on a mismatch print it and exit 1.
fn check(name: &str, p: &Conv2dS8Params, k: &mut Bufs) -> (u32, u32) {
    let n = p.output_len();
    k.want[..n].fill(0x5a);
    k.got[..n].fill(-0x5b);
    let (x, w, b, rq) = (
        &k.x[..p.input_len()],
        &k.w[..p.weight_len()],
        &k.b[..p.out_c],
        &k.rq[..p.out_c],
    );
    let want = &mut k.want[..n];
    let (mut ran_p, mut ran_d) = (Ok(()), Ok(()));
    let t_portable = ticks(|| ran_p = conv2d_3x3_s8_portable(p, x, w, b, rq.into(), want));
    let got = &mut k.got[..n];
    let t_dsp = ticks(|| ran_d = conv2d_3x3_s8(p, x, w, b, rq.into(), got));
    if let (Err(e), _) | (_, Err(e)) = (ran_p, ran_d) {
        hprintln!("REFUSED {}: {:?}: {}", name, p, e.0);
        debug::exit(debug::EXIT_FAILURE);
    }
    if let Some(i) = (0..n).find(|&i| k.want[i] != k.got[i]) {
        let (px, o) = (i / p.out_c, i % p.out_c);
        hprintln!(
            "MISMATCH {}: {:?}\n  output {} (pixel ({}, {}), channel {}): dsp {} portable {}; bias {} requant {:?}",
            name,
            p,
            i,
            px / p.out_w(),
            px % p.out_w(),
            o,
            k.got[i],
            k.want[i],
            k.b[o],
            k.rq[o]
        );
        debug::exit(debug::EXIT_FAILURE);
    }
    (t_portable, t_dsp)
}

/// [`check`] for int16 outputs; on a mismatch or a refusal print it and exit 1.
fn check16(p: &Conv2dS8Params, k: &mut Bufs) {
    let n = p.output_len();
    k.want16[..n].fill(0x5a5a);
    k.got16[..n].fill(-0x5b5b);
    let (x, w, b, rq) = (
        &k.x[..p.input_len()],
        &k.w[..p.weight_len()],
        &k.b[..p.out_c],
        &k.rq[..p.out_c],
    );
    let ran_p = conv2d_3x3_s8_portable(p, x, w, b, rq.into(), &mut k.want16[..n]);
    let ran_d = conv2d_3x3_s8(p, x, w, b, rq.into(), &mut k.got16[..n]);
    if let (Err(e), _) | (_, Err(e)) = (ran_p, ran_d) {
        hprintln!("REFUSED int16: {:?}: {}", p, e.0);
        debug::exit(debug::EXIT_FAILURE);
    }
    if let Some(i) = (0..n).find(|&i| k.want16[i] != k.got16[i]) {
        hprintln!(
            "MISMATCH int16: {:?}\n  output {}: dsp {} portable {}",
            p,
            i,
            k.got16[i],
            k.want16[i]
        );
        debug::exit(debug::EXIT_FAILURE);
    }
}

/// Instructions per SysTick tick, measured on a loop of known length.
fn calibrate() -> u32 {
    const N: u32 = 100_000;
    let t = ticks(|| {
        // 2 instructions per iteration (subs, bne): 2·N in all.
        let mut n = N;
        // SAFETY: a register-only countdown loop.
        unsafe {
            core::arch::asm!("1:", "subs {0}, {0}, #1", "bne 1b", inout(reg) n, options(nomem, nostack));
        }
        let _ = n;
    });
    (2 * N + t / 2) / t.max(1)
}

/// Random conv shapes, int8 then int16 outputs: the DSP kernel equals the portable one.
fn check_random_convs(rng: &mut Rng, k: &mut Bufs) {
    for case in 0..RANDOM_CASES {
        let p = random_shape(rng, case, (-128, 127));
        fill(rng, &p, k);
        check("random", &p, k);
    }
    hprintln!("{} random shapes: DSP == portable", RANDOM_CASES);

    // int16 outputs (blob v3's BU logits): the step's BU group shape, then
    // random shapes, output zero points across the int16 range.
    for case in 0..RANDOM_CASES16 {
        let p = if case == 0 {
            Conv2dS8Params {
                in_h: 32,
                in_w: 32,
                in_c: 32,
                out_c: 4,
                stride: 1,
                input_zp: -128,
                output_zp: 0,
                leaky: None,
            }
        } else {
            random_shape(rng, case, (-32768, 32767))
        };
        fill(rng, &p, k);
        check16(&p, k);
    }
    hprintln!("{} int16-output shapes: DSP == portable", RANDOM_CASES16);
}

/// `dot_s8_s16` on random lengths and offsets; leaves random activations in `xs`.
fn check_dot(rng: &mut Rng, k: &mut Bufs, xs: &mut [i16; 301]) {
    // dot_s8_s16: random lengths (tails of 0..3), activations at odd halfword
    // offsets (unaligned word loads), a quarter of the values at the extremes.
    for case in 0..2000u32 {
        let n = rng.range(0, 300) as usize;
        let off = (rng.next() % 2) as usize;
        for v in &mut k.w[..n] {
            *v = rng.i8();
        }
        for v in &mut xs[..n + off] {
            *v = match rng.next() % 8 {
                0 => i16::MIN,
                1 => i16::MAX,
                _ => rng.next() as i16,
            };
        }
        let (w, x) = (&k.w[..n], &xs[off..off + n]);
        let (want, got) = (dot_s8_s16_portable(w, x), dot_s8_s16(w, x));
        if want != got {
            hprintln!(
                "MISMATCH dot_s8_s16 case {}: n {} offset {}: dsp {} portable {}",
                case,
                n,
                off,
                got,
                want
            );
            debug::exit(debug::EXIT_FAILURE);
        }
    }
    hprintln!("2000 random dot_s8_s16: DSP == portable");
}

/// The model's conv shapes: checked, and their instructions per MAC printed as a table.
fn bench_convs(rng: &mut Rng, k: &mut Bufs, per_tick: u32) {
    let shape = |in_h, in_c, out_c, stride, leaky: bool| Conv2dS8Params {
        in_h,
        in_w: in_h,
        in_c,
        out_c,
        stride,
        input_zp: -128,
        output_zp: -5,
        leaky: leaky.then_some(LEAKY_SLOPE),
    };
    let real = [
        ("trunk 1: 64x64x3 -> 32x32x16 s2", shape(64, 3, 16, 2, true)),
        ("trunk 2: 32x32x16 -> 32x32x32", shape(32, 16, 32, 1, true)),
        ("BU head: 32x32x32 -> 32x32x16", shape(32, 32, 16, 1, false)),
        (
            "BU group: 32x32x32 -> 32x32x4 (the step's call)",
            shape(32, 32, 4, 1, false),
        ),
        ("TD head: 32x32x32 -> 32x32x32", shape(32, 32, 32, 1, true)),
    ];
    hprintln!("| conv | MACs | portable insn/MAC | DSP insn/MAC |");
    hprintln!("|---|---:|---:|---:|");
    let (mut all_portable, mut all_dsp) = (0u64, 0u64);
    for (i, (name, p)) in real.iter().enumerate() {
        let mut p = *p;
        p.input_zp = rng.range(-128, 127);
        fill(rng, &p, k);
        // Realistic multipliers, so the outputs are not all saturated.
        for o in 0..p.out_c {
            k.b[o] = rng.range(-20_000, 20_000);
            k.rq[o] =
                Requant::new_checked((1 << 30) + (rng.next() >> 2) as i32, -12).unwrap_or_default();
        }
        let (tp, td) = check(name, &p, k);
        let (ip, id) = (tp as u64 * per_tick as u64, td as u64 * per_tick as u64);
        // The total is what the step runs: the BU head as four groups of four.
        let times = [1, 1, 0, 4, 1][i];
        all_portable += times * ip;
        all_dsp += times * id;
        let macs = p.macs() as u64;
        hprintln!(
            "| {} | {} | {}.{:02} | {}.{:02} |",
            name,
            macs,
            ip / macs,
            (ip * 100 / macs) % 100,
            id / macs,
            (id * 100 / macs) % 100
        );
    }
    hprintln!(
        "| the four convs as the step runs them (BU head: 4 groups of 4) | 19.3 M | {}.{} M insns | {}.{} M insns |",
        all_portable / 1_000_000,
        (all_portable / 100_000) % 10,
        all_dsp / 1_000_000,
        (all_dsp / 100_000) % 10
    );
}

/// `dot_s8_s16` at the LSTM's row length: instructions per MAC.
fn bench_dot(k: &Bufs, xs: &[i16; 301], per_tick: u32) {
    // dense_s16-sized work: 96 rows of 96 (the LSTM input rows of the model are 96 long).
    let (x, w) = (&xs[..96], &k.w[..96 * 96]);
    let mut sink = 0i32;
    let tp = ticks(|| {
        for row in w.chunks_exact(96) {
            sink = sink.wrapping_add(dot_s8_s16_portable(core::hint::black_box(row), x));
        }
    });
    let td = ticks(|| {
        for row in w.chunks_exact(96) {
            sink = sink.wrapping_sub(dot_s8_s16(core::hint::black_box(row), x));
        }
    });
    let macs = 96 * 96u64;
    let (ip, id) = (tp as u64 * per_tick as u64, td as u64 * per_tick as u64);
    hprintln!(
        "| dot_s8_s16, 96 rows x 96 | {} | {}.{:02} | {}.{:02} | (portable sums - DSP sums: {})",
        macs,
        ip / macs,
        (ip * 100 / macs) % 100,
        id / macs,
        (id * 100 / macs) % 100,
        sink
    );
}

/// `bu_pool_s16` on several kinds of maps: checked, and its instructions per MAC.
fn check_pool(rng: &mut Rng, k: &mut Bufs, per_tick: u32) {
    // bu_pool_s16 (16 maps × 1024 positions × 32 channels): softmax-like maps,
    // maps with negative entries, one-spike maps, sharp maps (mostly zeros, as
    // the BU maps at τ_BU = 0.01: the DSP path skips zero map words); random
    // features and zero points.
    {
        let shape = MapShape {
            h: 32,
            w: 32,
            c: 32,
        };
        let (mut tp, mut td) = (0u64, 0u64);
        let maps = &mut k.maps;
        for case in 0..8u32 {
            for (i, v) in maps[..16 * 1024].iter_mut().enumerate() {
                *v = match case % 4 {
                    0 => (rng.next() % 64) as i16,
                    1 => rng.range(-2000, 2100) as i16,
                    3 => {
                        if rng.next().is_multiple_of(16) {
                            rng.range(-3, 32767) as i16
                        } else {
                            0
                        }
                    }
                    _ => {
                        if i % 1024 == (case as usize * 37) % 1024 {
                            32000
                        } else {
                            (rng.next() % 4) as i16
                        }
                    }
                };
            }
            for v in &mut k.x[..32 * 1024] {
                *v = rng.i8();
            }
            let (zp, rq) = (rng.range(-128, 127), rng.requant());
            let mut want = [0i16; 16 * 32];
            let mut got = [1i16; 16 * 32];
            let (m, f) = (&maps[..16 * 1024], &k.x[..32 * 1024]);
            let (mut ran_p, mut ran_d) = (Ok(()), Ok(()));
            tp += ticks(|| ran_p = bu_pool_s16_portable(m, 16, f, shape, zp, rq, &mut want)) as u64;
            td += ticks(|| ran_d = bu_pool_s16(m, 16, f, shape, zp, rq, &mut got)) as u64;
            if ran_p.is_err() || ran_d.is_err() {
                hprintln!("REFUSED bu_pool_s16 case {}", case);
                debug::exit(debug::EXIT_FAILURE);
            }
            if let Some(i) = (0..want.len()).find(|&i| want[i] != got[i]) {
                hprintln!(
                    "MISMATCH bu_pool_s16 case {}: token {} value {}: dsp {} portable {}",
                    case,
                    i / 32,
                    i % 32,
                    got[i],
                    want[i]
                );
                debug::exit(debug::EXIT_FAILURE);
            }
        }
        hprintln!("8 random bu_pool_s16: DSP == portable");
        let (ip, id) = (tp * per_tick as u64 / 8, td * per_tick as u64 / 8);
        let macs = 16 * 1024 * 32u64;
        hprintln!(
            "| bu_pool_s16, 16 maps x 1024 x 32 | {} | {}.{:02} | {}.{:02} |",
            macs,
            ip / macs,
            (ip * 100 / macs) % 100,
            id / macs,
            (id * 100 / macs) % 100
        );
    }
}

#[entry]
fn main() -> ! {
    let mut cp = cortex_m::Peripherals::take().unwrap();
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(0x00ff_ffff);
    cp.SYST.clear_current();
    cp.SYST.disable_interrupt();
    cp.SYST.enable_counter();
    let per_tick = calibrate();
    hprintln!(
        "kernel-check-m7: SysTick = {} instructions per tick (under -icount shift=0)",
        per_tick
    );

    // Stack, not statics: no `static mut`, and mps2-an500's 4 MiB RAM holds it.
    let mut k = Bufs {
        x: [0; MAX_X],
        w: [0; MAX_W],
        b: [0; 32],
        rq: [Requant::default(); 32],
        want: [0; MAX_ACT],
        got: [0; MAX_ACT],
        want16: [0; MAX_ACT16],
        got16: [0; MAX_ACT16],
        maps: [0; 16 * 1024],
    };
    let mut rng = Rng(0x0a3f_00d5_eed5_1234);
    check_random_convs(&mut rng, &mut k);
    let mut xs = [0i16; 301];
    check_dot(&mut rng, &mut k, &mut xs);
    bench_convs(&mut rng, &mut k, per_tick);
    bench_dot(&k, &xs, per_tick);
    check_pool(&mut rng, &mut k, per_tick);
    hprintln!("kernel-check-m7: all DSP kernels bit-identical to the portable kernels");
    debug::exit(debug::EXIT_SUCCESS);
    // Not reached: QEMU ends at the semihosting exit.
    cortex_m::asm::udf()
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    hprintln!("kernel-check-m7 panicked: {}", info);
    debug::exit(debug::EXIT_FAILURE);
    cortex_m::asm::udf()
}
