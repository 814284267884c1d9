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

/// What boot made of a flash image ([`boot`]): ready with the validated blob, or safe
/// with the reason. One of the two, never both: the type cannot hold "safe, with a blob".
#[derive(Debug)]
// The blob view is ~0.6 KB and the reason a few bytes: boot runs once and there is no
// heap to box into on the controller, so the size difference costs nothing.
#[allow(clippy::large_enum_variant)]
pub enum Boot<'flash> {
    /// The image's header, the blob's CRC and identity, and the runtime's blob parser
    /// all passed: the controller may step.
    Ready(Controller<'flash>),
    /// Refused: the controller holds the safe command and reports this reason.
    Safe(BootError),
}

impl<'flash> Boot<'flash> {
    /// Ready or safe.
    pub fn mode(&self) -> Mode {
        match self {
            Boot::Ready(_) => Mode::Ready,
            Boot::Safe(_) => Mode::Safe,
        }
    }

    /// The controller, or why there is none.
    pub fn into_result(self) -> Result<Controller<'flash>, BootError> {
        match self {
            Boot::Ready(c) => Ok(c),
            Boot::Safe(e) => Err(e),
        }
    }
}

/// The firmware's one boot entry point: parse the flash image once — boot header,
/// blob CRC, the header's identity of the blob, then the runtime's blob parser (format
/// version, config against the compiled capacities). `image` must start 16-byte aligned,
/// as flash does. Never panics: every refusal is [`Boot::Safe`] with its reason.
pub fn boot(image: &[u8]) -> Boot<'_> {
    if image.is_empty() {
        return Boot::Safe(BootError::EmptyFlash);
    }
    let img = match FlashImage::parse(image) {
        Ok(img) => img,
        Err(e) => return Boot::Safe(BootError::Flash(e)),
    };
    match Blob::parse(img.blob()) {
        Ok(blob) => Boot::Ready(Controller { blob }),
        Err(e) => Boot::Safe(BootError::Blob(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_flash_is_refused_with_its_reason() {
        let b = boot(&[]);
        assert_eq!(b.mode(), Mode::Safe);
        assert_eq!(b.into_result().unwrap_err(), BootError::EmptyFlash);
    }

    /// Flash bytes: 16-byte aligned, as the model partition is.
    struct Flash(std::vec::Vec<u128>, usize);

    impl Flash {
        fn of(bytes: &[u8]) -> Flash {
            let mut f = Flash(std::vec![0; bytes.len().div_ceil(16)], bytes.len());
            f.bytes_mut().copy_from_slice(bytes);
            f
        }
        fn bytes(&self) -> &[u8] {
            &bytemuck::cast_slice::<u128, u8>(&self.0)[..self.1]
        }
        fn bytes_mut(&mut self) -> &mut [u8] {
            &mut bytemuck::cast_slice_mut::<u128, u8>(&mut self.0)[..self.1]
        }
    }

    /// The committed default model's blob and a flash image of it (sized to
    /// header + blob: the checks are those of the 2 MiB image).
    fn default_model_image() -> (std::vec::Vec<u8>, Flash) {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/model.a3b");
        let blob = std::fs::read(path).expect("models/default/model.a3b");
        let mut img = std::vec![0u8; flash::BLOB_OFFSET + blob.len()];
        flash::write_image(&blob, &mut img).expect("the committed blob fits an image");
        (blob, Flash::of(&img))
    }

    fn safe_reason<P: firmware::Policy>(fw: &firmware::Firmware<P>) -> std::string::String {
        match fw.hello().boot {
            link::BootStatus::Safe { reason } => reason.as_str().into(),
            ready => panic!("booted: {ready:?}"),
        }
    }

    #[test]
    fn the_committed_default_model_boots_from_a_v2_image() {
        let (blob, img) = default_model_image();
        let c = boot(img.bytes()).into_result().unwrap();
        let h = *FlashImage::parse(img.bytes()).unwrap().header();
        // The header names the model by its own CRC, the one the hello reports.
        assert_eq!(h.blob_crc, c.report().crc);
        assert_eq!(h.blob_len as usize, blob.len());
        let mut state = std::boxed::Box::<a3rnn_runtime::step::State>::default();
        let mut scratch = std::boxed::Box::<a3rnn_runtime::step::Scratch>::default();
        let fw = model::boot_model(img.bytes(), &mut state, &mut scratch);
        assert_eq!(fw.mode(), Mode::Ready);
    }

    #[test]
    fn another_model_swapped_into_the_image_is_refused_at_boot_with_its_reason() {
        let (blob, mut img) = default_model_image();
        // Another model of the same length: one weight byte changed, its own
        // CRC made right, so it is a valid blob on its own.
        let at = Blob::parse(Flash::of(&blob).bytes())
            .unwrap()
            .tensors()
            .next()
            .unwrap()
            .offset as usize;
        let mut other = blob.clone();
        let n = other.len();
        other[at] ^= 0x01;
        let crc = a3rnn_runtime::blob::CRC.checksum(&other[..n - 4]);
        other[n - 4..].copy_from_slice(&crc.to_le_bytes());
        assert!(Blob::parse(Flash::of(&other).bytes()).is_ok());
        img.bytes_mut()[flash::BLOB_OFFSET..].copy_from_slice(&other);
        let e = boot(img.bytes()).into_result().unwrap_err();
        assert!(
            matches!(e, BootError::Flash(FlashError::BlobSwapped { blob: b, .. }) if b == crc),
            "{e:?}"
        );
        let mut state = std::boxed::Box::<a3rnn_runtime::step::State>::default();
        let mut scratch = std::boxed::Box::<a3rnn_runtime::step::Scratch>::default();
        let fw = model::boot_model(img.bytes(), &mut state, &mut scratch);
        assert_eq!(fw.mode(), Mode::Safe);
        let why = safe_reason(&fw);
        assert!(
            why.contains("refused at boot") && why.contains("not the one the boot header names"),
            "{why}"
        );
        // Negative twin: the image made for that model boots it.
        let mut own = std::vec![0u8; flash::BLOB_OFFSET + n];
        flash::write_image(&other, &mut own).unwrap();
        assert_eq!(boot(Flash::of(&own).bytes()).mode(), Mode::Ready);
    }

    #[test]
    fn a_version_1_image_of_the_committed_model_is_refused_naming_both_versions() {
        let (blob, mut img) = default_model_image();
        // What v1's `a3 flash` wrote: version 1, the CRC over the whole blob.
        let h = img.bytes_mut();
        h[flash::hdr::VERSION..flash::hdr::VERSION + 2].copy_from_slice(&1u16.to_le_bytes());
        let whole = a3rnn_runtime::blob::CRC.checksum(&blob);
        h[flash::hdr::BLOB_CRC..flash::hdr::BLOB_CRC + 4].copy_from_slice(&whole.to_le_bytes());
        let hcrc = a3rnn_runtime::blob::CRC.checksum(&h[..flash::hdr::HEADER_CRC]);
        h[flash::hdr::HEADER_CRC..flash::hdr::HEADER_CRC + 4].copy_from_slice(&hcrc.to_le_bytes());
        assert_eq!(
            boot(img.bytes()).into_result().unwrap_err(),
            BootError::Flash(FlashError::UnsupportedVersion { found: 1 })
        );
        let fw = firmware::Firmware::boot(boot(img.bytes()), |_| Ok(firmware::HoldPolicy));
        let why = safe_reason(&fw);
        assert!(
            why.contains("version 1") && why.contains("version 2") && why.contains("a3 flash"),
            "{why}"
        );
    }

    #[test]
    fn erased_flash_is_refused_at_boot() {
        // Erased NOR flash reads 0xFF; aligned so only the content is judged.
        #[repr(align(16))]
        struct Aligned([u8; 4096]);
        let flash = Aligned([0xFF; 4096]);
        let b = boot(&flash.0);
        assert_eq!(b.mode(), Mode::Safe);
        assert!(matches!(b, Boot::Safe(BootError::Flash(_))), "{b:?}");
    }
}
