//! Host process of the firmware: `firmware-sim FLASH_IMAGE` boots from the
//! image file and then serves the link on stdin/stdout until stdin closes
//! (exit 0). A refused image does not stop it: it serves in safe mode and
//! answers every hello with the reason. The boot line goes to stderr.
//!
//! The firmware runs the fixed-point A³RNN step on the blob in flash;
//! `firmware-sim --hold FLASH_IMAGE` runs `HoldPolicy` instead (holds the
//! observed joints: the link's own tests, independent of any model).
//!
//! `firmware-sim --check FLASH_IMAGE` only boots and prints the boot line on
//! stdout: exit 0 = ready, 2 = refused (the reason is printed).
//!
//! The tick cost is measured here, outside the control logic: a wall-clock
//! meter (ns since start) the firmware reads around each policy call.
use a3rnn_firmware_sim::firmware::{CostMeter, Firmware, Policy};
use a3rnn_firmware_sim::{boot, Boot};
use std::io::{Read, Write};
use std::process::ExitCode;
use std::time::Instant;

struct WallMeter(Instant);

impl CostMeter for WallMeter {
    fn now(&mut self) -> u64 {
        u64::try_from(self.0.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (check, hold, path) = match args.as_slice() {
        [p] if !p.starts_with("--") => (false, false, p.clone()),
        [c, p] if c == "--check" => (true, false, p.clone()),
        [c, p] if c == "--hold" => (false, true, p.clone()),
        _ => {
            eprintln!("usage: firmware-sim [--check | --hold] FLASH_IMAGE");
            return ExitCode::from(64);
        }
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
    let image = &flash[..bytes.len()];
    if check {
        return match boot(image) {
            Boot::Ready(c) => {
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
            Boot::Safe(e) => {
                println!("boot: safe mode: {e}");
                ExitCode::from(2)
            }
        };
    }
    // The policy the firmware runs: the fixed-point A³RNN step on the blob in
    // flash (state and arena boxed here; statics on the MCU).
    if hold {
        return serve(Firmware::boot(boot(image), |_| {
            Ok(a3rnn_firmware_sim::firmware::HoldPolicy)
        }));
    }
    let mut state = Box::<a3rnn_runtime::step::State>::default();
    let mut scratch = Box::<a3rnn_runtime::step::Scratch>::default();
    let fw = a3rnn_firmware_sim::model::boot_model(image, &mut state, &mut scratch);
    serve(fw)
}

fn serve<P: Policy>(mut fw: Firmware<P>) -> ExitCode {
    match &fw.hello().boot {
        a3rnn_firmware_sim::link::BootStatus::Ready {
            blob_len, blob_crc, ..
        } => eprintln!("firmware-sim: boot: ready: blob {blob_len} bytes, crc {blob_crc:08x}"),
        a3rnn_firmware_sim::link::BootStatus::Safe { reason } => {
            eprintln!("firmware-sim: boot: safe mode: {reason}")
        }
    }
    let mut meter = WallMeter(Instant::now());
    let mut stdin = std::io::stdin().lock();
    let mut stdout = std::io::stdout().lock();
    let mut buf = vec![0u8; 16 * 1024];
    let mut write_failed = None;
    loop {
        let n = match stdin.read(&mut buf) {
            Ok(0) => return ExitCode::SUCCESS,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => {
                eprintln!("firmware-sim: reading the link: {e}");
                return ExitCode::from(74);
            }
        };
        fw.feed(&buf[..n], &mut meter, &mut |frame: &[u8]| {
            if write_failed.is_none() {
                if let Err(e) = stdout.write_all(frame).and_then(|_| stdout.flush()) {
                    write_failed = Some(e);
                }
            }
        });
        if let Some(e) = write_failed.take() {
            // The host is gone (broken pipe): nothing left to answer.
            eprintln!("firmware-sim: writing the link: {e}");
            return ExitCode::from(74);
        }
    }
}
