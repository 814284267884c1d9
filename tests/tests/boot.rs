//! Cross-crate: a blob written by the host tools boots the firmware, and a
//! corrupted one is refused at boot with its reason.
use a3rnn_data::blob_writer::{synthetic_spec, write_blob, AlignedBlob};
use a3rnn_firmware_sim::{boot_or_safe, BootError, Mode};
use a3rnn_runtime::blob::BlobError;
use a3rnn_runtime::config::{ModelConfig, Variant};

#[test]
fn host_written_blob_boots_the_firmware_for_every_variant() {
    for v in Variant::ALL {
        let cfg = ModelConfig {
            variant: v,
            ..ModelConfig::default()
        };
        let bytes = write_blob(&synthetic_spec(cfg, 1)).expect("writer accepts a valid spec");
        let flash = AlignedBlob::from_bytes(&bytes);
        let (mode, r) = boot_or_safe(flash.bytes());
        assert_eq!(mode, Mode::Ready, "{v:?}");
        let report = r.unwrap().report();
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
    let flash = AlignedBlob::from_bytes(&bad);
    let (mode, r) = boot_or_safe(flash.bytes());
    assert_eq!(mode, Mode::Safe);
    let err = r.unwrap_err();
    assert!(
        matches!(err, BootError::Blob(BlobError::CrcMismatch { .. })),
        "{err:?}"
    );
    assert!(err.to_string().contains("refused at boot"));
}
