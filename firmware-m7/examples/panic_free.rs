//! The link-time panic-free proof: the whole firmware
//! ([`a3rnn_firmware_m7::run`]: boot, link decode, the fixed-point step,
//! safety, encode, the bench) with a panic handler that calls a function
//! nothing defines. The optimised build links only if no call to the panic
//! handler survives, i.e. no panic path is left. Built by `scripts/test.sh`
//! (`scripts/build-m7.sh --example panic_free`), and once more with
//! `--features deliberate-panic`, which must fail to link; never run.
#![no_std]
#![no_main]

use cortex_m_rt::entry;

#[entry]
fn main() -> ! {
    #[cfg(feature = "deliberate-panic")]
    {
        let v = [0u8; 4];
        core::hint::black_box(v[core::hint::black_box(4usize)]);
    }
    a3rnn_firmware_m7::run()
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    extern "C" {
        /// Never defined: a reference to it is a surviving panic path.
        fn a3rnn_firmware_m7_has_a_panic_path() -> !;
    }
    // SAFETY: cannot link, so cannot run, unless it is unreachable.
    unsafe { a3rnn_firmware_m7_has_a_panic_path() }
}
