//! `a3 flash MODEL.a3b --image flash.bin [--json]`: put a model blob into a
//! flash image the way probe-rs or espflash program a part: check what is
//! about to be flashed, erase and program with a progress bar, read back and
//! verify, and only then let the new image replace the old one.
//!
//! The image layout (boot header, blob at offset 256, erased `0xFF` elsewhere)
//! is the firmware's own, `a3rnn_firmware_sim::flash`. The blob is refused
//! before anything is written if the runtime's parser refuses it (the firmware
//! would boot into safe mode). The image is written beside its target
//! (`a3rnn_data::fsutil`) and renamed over it after the read-back verify passed, so
//! a failed or interrupted flash leaves the previous image as it was.
use a3rnn_data::blob_writer::AlignedBlob;
use a3rnn_data::fsutil::{check_output, AtomicFile};
use a3rnn_firmware_sim::flash::{self, BootHeader, FlashImage, FLASH_SIZE};
use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// Bytes programmed (and verified) per progress step: one 64 KiB flash sector.
const SECTOR: usize = 64 * 1024;

/// Arguments of `a3 flash`.
#[derive(clap::Args, Debug)]
#[command(after_help = "Example:\n  a3 flash models/default/model.a3b --image runs/flash.bin")]
pub struct FlashArgs {
    /// The model blob (what `a3 quantize` writes).
    pub blob: PathBuf,
    /// The flash image file to write (replaced only when the new one verified).
    #[arg(long)]
    pub image: PathBuf,
    /// Size of the flash partition, bytes (the controller's is 2 MiB).
    #[arg(long, default_value_t = FLASH_SIZE, value_parser = crate::limits::image_size)]
    pub image_size: usize,
    /// Print a JSON summary instead of text.
    #[arg(long)]
    pub json: bool,
}

/// What was flashed.
#[derive(Clone, Debug)]
pub struct FlashReport {
    /// The image file.
    pub image: PathBuf,
    /// The boot header written.
    pub header: BootHeader,
    /// The blob's own CRC-32 (what `a3 inspect` and the firmware's hello
    /// report); boot header v2's `blob_crc` is the same number (it identifies the blob).
    pub model_crc: u32,
    /// Tensors in the blob.
    pub tensors: usize,
    /// The model variant.
    pub variant: &'static str,
}

/// Run `a3 flash`.
pub fn run(args: &FlashArgs) -> anyhow::Result<()> {
    let r = flash_file(&args.blob, &args.image, args.image_size, !args.json)?;
    if args.json {
        let h = &r.header;
        println!(
            "{}",
            json!({
                "image": r.image.display().to_string(),
                "image_len": h.image_len,
                "blob": args.blob.display().to_string(),
                "blob_offset": h.blob_offset,
                "blob_len": h.blob_len,
                "model_crc": format!("{:08x}", r.model_crc),
                "blob_crc": format!("{:08x}", h.blob_crc),
                "header_crc": format!("{:08x}", h.header_crc),
                "tensors": r.tensors,
                "variant": r.variant,
                "verified": true,
            })
        );
    } else {
        let h = &r.header;
        println!(
            "flashed {} ({} bytes, crc {:08x}, {} tensors, variant {}) into {} at offset {} of {} bytes (boot header: blob crc {:08x}); read back and verified: the firmware will boot it",
            args.blob.display(),
            h.blob_len,
            r.model_crc,
            r.tensors,
            r.variant,
            r.image.display(),
            h.blob_offset,
            h.image_len,
            h.blob_crc
        );
    }
    Ok(())
}

/// Flash `blob_path` into `image_path` (`image_size` bytes). `progress` shows a bar.
pub fn flash_file(
    blob_path: &Path,
    image_path: &Path,
    image_size: usize,
    progress: bool,
) -> anyhow::Result<FlashReport> {
    check_output("--image", image_path, &[("the blob", blob_path)])?;
    let blob = AlignedBlob::read(blob_path)
        .with_context(|| format!("cannot read the blob {}", blob_path.display()))?;
    // The firmware's own boot check, on the blob alone: refuse before writing.
    let parsed = blob.parse().map_err(|e| {
        anyhow::anyhow!(
            "{} is refused by the runtime's blob parser: {e}. Nothing was flashed; the firmware would stay in safe mode with this blob",
            blob_path.display()
        )
    })?;
    let tensors = parsed.tensor_count();
    let model_crc = parsed.crc();
    let variant = parsed.config().variant.name();
    // Only the blob's own bytes go to flash (a longer file's tail is not the blob's).
    let blob_bytes = &blob.bytes()[..parsed.total_len()];
    let mut image = vec![0u8; image_size];
    let header = flash::write_image(blob_bytes, &mut image)
        .map_err(|e| anyhow::anyhow!("cannot flash {}: {e}", blob_path.display()))?;

    let bar = if progress {
        ProgressBar::new(2 * image_size as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{prefix:>8} [{bar:30}] {bytes}/{total_bytes} {msg}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix("flash");
    bar.set_message("programming");
    let mut out = AtomicFile::create(image_path)
        .with_context(|| format!("cannot write the image {}", image_path.display()))?;
    for sector in image.chunks(SECTOR) {
        out.write_all(sector)
            .with_context(|| format!("writing {}", out.tmp_path().display()))?;
        bar.inc(sector.len() as u64);
    }
    out.file()
        .sync_all()
        .with_context(|| format!("writing {}", out.tmp_path().display()))?;

    // Read back what is on disk and compare, then boot-check the read-back bytes.
    bar.set_message("verifying");
    let mut back = Vec::with_capacity(image_size);
    let mut f = std::fs::File::open(out.tmp_path())
        .with_context(|| format!("reading back {}", out.tmp_path().display()))?;
    let mut buf = vec![0u8; SECTOR];
    loop {
        let n = f
            .read(&mut buf)
            .with_context(|| format!("reading back {}", out.tmp_path().display()))?;
        if n == 0 {
            break;
        }
        back.extend_from_slice(&buf[..n]);
        bar.inc(n as u64);
    }
    if back != image {
        let at = back
            .iter()
            .zip(&image)
            .position(|(a, b)| a != b)
            .unwrap_or(back.len().min(image.len()));
        bail!(
            "read-back verify failed: {} differs from what was programmed at byte {at} ({} of {} bytes read back); the previous image is untouched",
            out.tmp_path().display(),
            back.len(),
            image.len()
        );
    }
    let aligned = AlignedBlob::from_bytes(&back);
    let img = FlashImage::parse(aligned.bytes())
        .map_err(|e| anyhow::anyhow!("read-back verify failed: {e}"))?;
    if let a3rnn_firmware_sim::Boot::Safe(e) = a3rnn_firmware_sim::boot(aligned.bytes()) {
        bail!("read-back verify failed: {e}");
    }
    if *img.header() != header {
        bail!("read-back verify failed: the boot header read back differs from the one written");
    }
    out.commit()?;
    bar.finish_and_clear();
    Ok(FlashReport {
        image: image_path.to_path_buf(),
        header,
        model_crc,
        tensors,
        variant,
    })
}
