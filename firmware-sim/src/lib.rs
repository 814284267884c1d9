//! The a3rnn controller as firmware.
//!
//! This crate is the firmware's logic, `no_std` so the same code runs as a host
//! process and on a Cortex-M7:
//! - [`flash`]: the flash image (boot header + model blob) and its checked parse;
//! - boot (here): find the blob in the image, validate it once with the runtime's
//!   checked parser, and either come up ready or refuse with the reason. A refused
//!   blob is never half-run: the controller stays in [`Mode::Safe`];
//! - [`link`]: the host ⇄ firmware frames (postcard + COBS, versioned, CRC'd);
//! - [`safety`]: joint limits, per-tick change, watchdog (the one home of the values);
//! - [`firmware`]: the control logic over the link, generic over a [`firmware::Policy`].
#![no_std]
#![deny(missing_docs)]
#![forbid(unsafe_code)]

#[cfg(test)]
extern crate std;

pub mod firmware;
pub mod flash;
pub mod link;
pub mod model;
pub mod safety;

use a3rnn_runtime::blob::{Blob, BlobError};
use a3rnn_runtime::config::ModelConfig;
use core::fmt;
use flash::{FlashError, FlashImage};

/// Why the firmware refused to come up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BootError {
    /// The flash partition holds no bytes at all (nothing was flashed).
    EmptyFlash,
    /// The flash image's boot header or blob CRC is wrong.
    Flash(FlashError),
    /// The blob in flash failed validation; the runtime says why.
    Blob(BlobError),
    /// The blob parsed, but the fixed-point step cannot run it.
    Plan(a3rnn_runtime::step::PlanError),
}

impl fmt::Display for BootError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BootError::EmptyFlash => write!(f, "flash is empty: flash a model blob first"),
            BootError::Flash(e) => write!(f, "flash image refused at boot: {e}"),
            BootError::Blob(e) => write!(f, "model blob refused at boot: {e}"),
            BootError::Plan(e) => {
                write!(f, "model blob refused at boot: the step cannot run it: {e}")
            }
        }
    }
}

/// The controller's operating mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Blob validated; the controller may step.
    Ready,
    /// No valid blob: hold the safe command, never run the model.
    Safe,
}

/// What boot found, for the boot log line.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BootReport {
    /// Bytes of the validated blob.
    pub blob_len: usize,
    /// CRC-32 stored in (and verified over) the blob.
    pub crc: u32,
    /// Number of tensors in the blob's table.
    pub tensors: usize,
    /// The model configuration the blob carries.
    pub config: ModelConfig,
}

/// A booted controller: the validated blob, read in place from flash.
#[derive(Debug)]
pub struct Controller<'flash> {
    blob: Blob<'flash>,
}

impl<'flash> Controller<'flash> {
    /// Boot from a flash image ([`flash`]): boot header, blob CRC, then the
    /// runtime's blob parser (format version, config against the compiled
    /// capacities). `image` must start 16-byte aligned, as flash does.
    pub fn boot_image(image: &'flash [u8]) -> Result<Controller<'flash>, BootError> {
        let img = FlashImage::parse(image).map_err(BootError::Flash)?;
        Controller::boot(img.blob())
    }

    /// Boot from bytes whose first byte is the blob's first byte (no boot
    /// header). Bytes after the blob (erased flash) are ignored.
    pub fn boot(flash: &'flash [u8]) -> Result<Controller<'flash>, BootError> {
        if flash.is_empty() {
            return Err(BootError::EmptyFlash);
        }
        let blob = Blob::parse(flash).map_err(BootError::Blob)?;
        Ok(Controller { blob })
    }

    /// What boot validated.
    pub fn report(&self) -> BootReport {
        BootReport {
            blob_len: self.blob.total_len(),
            crc: self.blob.crc(),
            tensors: self.blob.tensor_count(),
            config: *self.blob.config(),
        }
    }

    /// The validated blob.
    pub fn blob(&self) -> &Blob<'flash> {
        &self.blob
    }
}

/// Boot a bare blob, turning a refusal into [`Mode::Safe`] with its reason (never a panic).
pub fn boot_or_safe(flash: &[u8]) -> (Mode, Result<Controller<'_>, BootError>) {
    match Controller::boot(flash) {
        Ok(c) => (Mode::Ready, Ok(c)),
        Err(e) => (Mode::Safe, Err(e)),
    }
}

/// Boot a flash image, turning a refusal into [`Mode::Safe`] with its reason.
pub fn boot_image_or_safe(image: &[u8]) -> (Mode, Result<Controller<'_>, BootError>) {
    match Controller::boot_image(image) {
        Ok(c) => (Mode::Ready, Ok(c)),
        Err(e) => (Mode::Safe, Err(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_flash_is_refused_with_its_reason() {
        let (mode, r) = boot_or_safe(&[]);
        assert_eq!(mode, Mode::Safe);
        assert_eq!(r.unwrap_err(), BootError::EmptyFlash);
    }

    #[test]
    fn erased_flash_is_refused_by_the_blob_parser() {
        // Erased NOR flash reads 0xFF; aligned so only the content is judged.
        #[repr(align(16))]
        struct Aligned([u8; 256]);
        let flash = Aligned([0xFF; 256]);
        let (mode, r) = boot_or_safe(&flash.0);
        assert_eq!(mode, Mode::Safe);
        assert!(matches!(r, Err(BootError::Blob(_))));
    }
}
