//! The link-time panic-free proof of the step: boot's checks (flash image,
//! blob), [`a3rnn_runtime::step::Plan::new`] and
//! [`a3rnn_runtime::step::step`] ([`a3rnn_firmware_m7::run_step`]) with a
//! panic handler that calls a function nothing defines. The optimised build
//! (the release profile: opt-level 3, fat LTO) links only if no call to the
//! panic handler survives, i.e. the step has no panic path left. Built by
//! `scripts/test.sh` (`scripts/build-m7.sh --example panic_free_step`), and
//! once more with `--features deliberate-panic`, which adds one index the
//! compiler cannot prove and so must fail to link (the check can fail).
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
    a3rnn_firmware_m7::run_step()
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    extern "C" {
        /// Never defined: a reference to it is a surviving panic path.
        fn a3rnn_firmware_m7_step_has_a_panic_path() -> !;
    }
    // SAFETY: cannot link, so cannot run, unless it is unreachable.
    unsafe { a3rnn_firmware_m7_step_has_a_panic_path() }
}
