//! Cross-crate: a blob written by the host tools boots the firmware, and a
//! corrupted one is refused at boot with its reason.
use a3rnn_data::blob_writer::{synthetic_spec, write_blob, AlignedBlob};
use a3rnn_firmware_sim::{boot, BootError, Mode};
use a3rnn_runtime::blob::BlobError;
use a3rnn_runtime::config::{ModelConfig, Variant};
use a3rnn_tests::flash_image;

#[test]
fn host_written_blob_boots_the_firmware_for_every_variant() {
    for v in Variant::ALL {
        let cfg = ModelConfig {
            variant: v,
            ..ModelConfig::default()
        };
        let bytes = write_blob(&synthetic_spec(cfg, 1)).expect("writer accepts a valid spec");
        let flash = AlignedBlob::from_bytes(&flash_image(&bytes));
        let b = boot(flash.bytes());
        assert_eq!(b.mode(), Mode::Ready, "{v:?}");
        let report = b.into_result().unwrap().report();
        assert_eq!(report.blob_len, bytes.len());
        assert_eq!(report.config, cfg);
    }
}

#[test]
fn corrupted_blob_is_refused_at_boot_with_a_crc_reason() {
    let bytes = write_blob(&synthetic_spec(ModelConfig::default(), 2)).unwrap();
    let mut bad = bytes.clone();
    let mid = bad.len() / 2;
    bad[mid] ^= 0x10;
    // Flashed, then corrupted in flash: the image's CRC check finds it.
    let mut img = flash_image(&bytes);
    img[a3rnn_firmware_sim::flash::BLOB_OFFSET + mid] ^= 0x10;
    let flash = AlignedBlob::from_bytes(&img);
    let b = boot(flash.bytes());
    assert_eq!(b.mode(), Mode::Safe);
    let err = b.into_result().unwrap_err();
    assert!(matches!(err, BootError::Flash(_)), "{err:?}");
    // A corrupted blob given as a bare blob is the runtime parser's refusal.
    assert!(matches!(
        a3rnn_runtime::blob::Blob::parse(AlignedBlob::from_bytes(&bad).bytes()),
        Err(BlobError::CrcMismatch { .. })
    ));
    assert!(err.to_string().contains("refused at boot"));
}
