//! Guest instructions, counted deterministically: under QEMU's `-icount
//! shift=0` one instruction is one virtual nanosecond and SysTick (core clock,
//! 25 MHz on mps2-an500) counts down once per 40 of them; the DWT cycle
//! counter is not emulated. `--bench` checks the factor against a loop of
//! known length (`calibrate`).
use a3rnn_firmware_sim::firmware::CostMeter;
use a3rnn_firmware_sim::model::StepProbe;
use a3rnn_runtime::blob::Act;
use a3rnn_runtime::step::{ActData, Part, Probe};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::SYST;

/// Guest instructions per SysTick count (25 MHz SysTick, 1 GHz icount clock).
pub const INSNS_PER_COUNT: u64 = 40;
/// SysTick is 24 bits: readings must come less than 2^24 counts (671 M
/// instructions) apart, which the firmware's readings around each policy
/// call and the probe's within a tick are by a wide margin.
const MASK: u32 = 0x00FF_FFFF;

/// Start SysTick free-running at its full 24-bit reload, no interrupt.
pub fn start(mut syst: SYST) {
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(MASK);
    syst.clear_current();
    syst.disable_interrupt();
    syst.enable_counter();
}

/// A monotonic instruction count from SysTick (accumulates the down-counts
/// between readings). Independent instances may read the same SysTick.
#[derive(Clone, Copy)]
pub struct InsnMeter {
    last: u32,
    acc: u64,
}

impl InsnMeter {
    /// A meter starting at 0 now.
    pub fn new() -> Self {
        InsnMeter {
            last: SYST::get_current() & MASK,
            acc: 0,
        }
    }
}

impl Default for InsnMeter {
    fn default() -> Self {
        Self::new()
    }
}

impl CostMeter for InsnMeter {
    fn now(&mut self) -> u64 {
        let cur = SYST::get_current() & MASK;
        // Down-counter: elapsed counts since the last reading, modulo 2^24.
        self.acc += u64::from(self.last.wrapping_sub(cur) & MASK);
        self.last = cur;
        self.acc * INSNS_PER_COUNT
    }
}

/// Number of activation points a probe can see.
pub const ACTS: usize = Act::ALL.len();

/// Instructions spent producing each activation point, summed over ticks:
/// the time from the previous activation (or the tick's start) to this one
/// is charged to it, so each figure is the layer that produced the point.
pub struct LayerProbe {
    meter: InsnMeter,
    last: u64,
    /// Per activation (`Act as usize`), total instructions.
    pub insns: [u64; ACTS],
    /// Ticks seen.
    pub ticks: u32,
}

impl LayerProbe {
    /// A probe with zero counts.
    pub fn new() -> Self {
        LayerProbe {
            meter: InsnMeter::new(),
            last: 0,
            insns: [0; ACTS],
            ticks: 0,
        }
    }
}

impl Default for LayerProbe {
    fn default() -> Self {
        Self::new()
    }
}

impl Probe for LayerProbe {
    fn act(&mut self, act: Act, _part: Part, _data: ActData<'_>) {
        let now = self.meter.now();
        if let Some(slot) = self.insns.get_mut(act as usize) {
            *slot += now - self.last;
        }
        self.last = now;
    }
}

impl StepProbe for LayerProbe {
    fn begin(&mut self) {
        self.ticks += 1;
        self.last = self.meter.now();
    }
}

/// Run a loop of exactly `2 * n` instructions (`subs`, `bne`) and return
/// (expected, measured) instructions for it, the meter's readings included.
pub fn calibrate(n: u32) -> (u64, u64) {
    let mut m = InsnMeter::new();
    let t0 = m.now();
    let mut k = n;
    // SAFETY: a register-only countdown loop: touches no memory or stack and
    // leaves every register but its own operand as it was.
    unsafe {
        core::arch::asm!(
            "2:",
            "subs {k}, {k}, #1",
            "bne 2b",
            k = inout(reg) k,
            options(nomem, nostack),
        );
    }
    let _ = k;
    let t1 = m.now();
    (2 * u64::from(n), t1 - t0)
}
