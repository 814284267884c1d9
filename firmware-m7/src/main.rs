//! The firmware binary: reset entry and panic handler around
//! [`a3rnn_firmware_m7::run`] (module docs there).
#![no_std]
#![no_main]

use a3rnn_firmware_m7::{semi, Out};
use cortex_m_rt::entry;

#[entry]
fn main() -> ! {
    a3rnn_firmware_m7::run()
}

/// A panic (none is expected: see `examples/panic_free.rs`) says where on
/// stderr and ends QEMU with exit status 101.
#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    use core::fmt::Write;
    if let Some(h) = semi::open(b":tt\0", 8) {
        let _ = writeln!(Out(h), "firmware-m7: panic: {info}");
    }
    semi::exit(101)
}
