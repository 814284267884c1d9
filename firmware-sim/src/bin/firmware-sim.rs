//! Host process of the firmware: boot from a flash image file and print the
//! boot log. Exit code 0 = ready, 2 = refused (the reason is printed).
use a3rnn_firmware_sim::{boot_or_safe, Mode};
use std::process::ExitCode;

fn main() -> ExitCode {
    let Some(path) = std::env::args().nth(1) else {
        eprintln!("usage: firmware-sim FLASH_IMAGE");
        return ExitCode::from(64);
    };
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("firmware-sim: cannot read flash image {path}: {e}");
            return ExitCode::from(66);
        }
    };
    // Flash is 16-byte aligned on the device; give the host copy the same alignment.
    let mut words = vec![0u128; bytes.len().div_ceil(16)];
    let flash: &mut [u8] = bytemuck::cast_slice_mut(&mut words);
    flash[..bytes.len()].copy_from_slice(&bytes);
    let (mode, boot) = boot_or_safe(&flash[..bytes.len()]);
    match (mode, boot) {
        (Mode::Ready, Ok(c)) => {
            let r = c.report();
            println!(
                "boot: ready: blob {} bytes, crc {:08x}, {} tensors, variant {}",
                r.blob_len,
                r.crc,
                r.tensors,
                r.config.variant.name()
            );
            ExitCode::SUCCESS
        }
        (_, Err(e)) => {
            println!("boot: safe mode: {e}");
            ExitCode::from(2)
        }
        (Mode::Safe, Ok(_)) => unreachable!("boot_or_safe pairs Safe with Err"),
    }
}
