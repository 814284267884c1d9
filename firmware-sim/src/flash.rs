//! The flash image: what `a3 flash` writes and what the firmware boots from.
//!
//! A fixed-size image ([`FLASH_SIZE`] = 2 MiB, the controller's model
//! partition) of NOR flash, erased = `0xFF`. A boot header at offset 0 says
//! where the model blob is and how to check it; the blob itself sits at
//! [`BLOB_OFFSET`] (16-byte aligned, so the runtime reads weights in place).
//! Everything that is neither header nor blob stays erased.
//!
//! Boot header, all integers little-endian ([`hdr`] holds the offsets):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `"A3FL"` |
//! | 4 | 2 | `u16` format version = 1 |
//! | 6 | 2 | `u16` header length = 32 |
//! | 8 | 4 | `u32` image length (bytes of the partition the image was made for) |
//! | 12 | 4 | `u32` blob offset, a multiple of 16, ≥ 32 |
//! | 16 | 4 | `u32` blob length, > 0 |
//! | 20 | 4 | `u32` CRC-32 of the blob bytes |
//! | 24 | 4 | reserved, `0` |
//! | 28 | 4 | `u32` CRC-32 of header bytes `0..28` |
//!
//! CRC-32 is the blob's own (ISO-HDLC, = zlib): [`a3rnn_runtime::blob::CRC`].
//! [`FlashImage::parse`] checks the header only as far as its own fields go
//! (it does not read the blob's format); boot then hands the blob bytes to
//! `Blob::parse`, which checks format version, config and capacities.
//! Like smoltcp's `new_checked`, the parse is the one place lengths are
//! checked; [`FlashImage::blob`] then is a plain slice.
use a3rnn_runtime::blob::CRC;
use core::fmt;

/// Bytes of the model partition a flash image fills.
pub const FLASH_SIZE: usize = 2 * 1024 * 1024;
/// What erased NOR flash reads.
pub const ERASED: u8 = 0xFF;
/// Magic at offset 0.
pub const MAGIC: [u8; 4] = *b"A3FL";
/// Boot header format version this firmware reads and `write_image` writes.
pub const VERSION: u16 = 1;
/// Bytes of the boot header.
pub const HEADER_LEN: usize = 32;
/// Where `write_image` puts the blob (one 256-byte flash page after the header).
pub const BLOB_OFFSET: usize = 256;
/// Alignment of the blob inside the image (the runtime's blob alignment).
pub const BLOB_ALIGN: usize = a3rnn_runtime::blob::layout::ALIGN;

const _: () = assert!(BLOB_OFFSET % BLOB_ALIGN == 0 && BLOB_OFFSET >= HEADER_LEN);

/// Offsets of the boot header's fields.
pub mod hdr {
    /// Magic.
    pub const MAGIC: usize = 0;
    /// Format version.
    pub const VERSION: usize = 4;
    /// Header length.
    pub const HEADER_LEN: usize = 6;
    /// Image length.
    pub const IMAGE_LEN: usize = 8;
    /// Blob offset.
    pub const BLOB_OFFSET: usize = 12;
    /// Blob length.
    pub const BLOB_LEN: usize = 16;
    /// Blob CRC.
    pub const BLOB_CRC: usize = 20;
    /// Reserved word.
    pub const RESERVED: usize = 24;
    /// Header CRC (over `0..HEADER_CRC`).
    pub const HEADER_CRC: usize = 28;
}

/// Why a flash image was refused (by [`FlashImage::parse`]) or could not be
/// written (by [`write_image`]). Every failure has its own variant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FlashError {
    /// Fewer bytes than a boot header.
    TooShort {
        /// Bytes there are.
        len: usize,
    },
    /// The header reads as erased flash: nothing was flashed.
    Erased,
    /// The first four bytes are not `"A3FL"`.
    BadMagic {
        /// What is there.
        found: [u8; 4],
    },
    /// A header format this firmware does not read.
    UnsupportedVersion {
        /// The header's version.
        found: u16,
    },
    /// The header length field is not [`HEADER_LEN`].
    BadHeaderLen {
        /// The field.
        found: u16,
    },
    /// The header's CRC does not match its bytes.
    HeaderCrc {
        /// CRC stored in the header.
        stored: u32,
        /// CRC of the header bytes.
        computed: u32,
    },
    /// The reserved word is not 0.
    ReservedNotZero {
        /// Its value.
        found: u32,
    },
    /// The image is shorter than the header says it is.
    ImageTruncated {
        /// The header's image length.
        stated: u32,
        /// Bytes there are.
        len: usize,
    },
    /// The blob offset is not a multiple of [`BLOB_ALIGN`] or overlaps the header.
    BadBlobOffset {
        /// The field.
        offset: u32,
    },
    /// The blob length is zero or the blob runs past the image.
    BadBlobLen {
        /// Blob offset.
        offset: u32,
        /// Blob length.
        len: u32,
        /// Image length.
        image_len: u32,
    },
    /// The blob's bytes do not match the CRC in the header.
    BlobCrc {
        /// CRC stored in the header.
        stored: u32,
        /// CRC of the blob bytes.
        computed: u32,
    },
    /// The output buffer cannot hold header, padding and blob (writing only).
    ImageTooSmall {
        /// Bytes the image needs.
        needed: usize,
        /// Bytes the buffer has.
        len: usize,
    },
    /// The blob is empty (writing only).
    EmptyBlob,
}

impl fmt::Display for FlashError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use FlashError::*;
        match *self {
            TooShort { len } => write!(
                f,
                "flash image is {len} bytes, shorter than its {HEADER_LEN}-byte boot header"
            ),
            Erased => write!(f, "flash is erased (no boot header): flash a model blob first"),
            BadMagic { found } => write!(
                f,
                "boot header magic is {found:02x?}, not \"A3FL\": not an a3rnn flash image"
            ),
            UnsupportedVersion { found } => write!(
                f,
                "boot header format version {found}, this firmware reads version {VERSION}"
            ),
            BadHeaderLen { found } => {
                write!(f, "boot header length field is {found}, expected {HEADER_LEN}")
            }
            HeaderCrc { stored, computed } => write!(
                f,
                "boot header CRC mismatch: stored {stored:08x}, computed {computed:08x} (header corrupted)"
            ),
            ReservedNotZero { found } => {
                write!(f, "boot header reserved word is {found:#x}, must be 0")
            }
            ImageTruncated { stated, len } => write!(
                f,
                "flash image is {len} bytes but its header says {stated}"
            ),
            BadBlobOffset { offset } => write!(
                f,
                "blob offset {offset} is not a multiple of {BLOB_ALIGN} past the {HEADER_LEN}-byte header"
            ),
            BadBlobLen {
                offset,
                len,
                image_len,
            } => write!(
                f,
                "blob of {len} bytes at offset {offset} does not fit in the {image_len}-byte image"
            ),
            BlobCrc { stored, computed } => write!(
                f,
                "blob CRC mismatch: header says {stored:08x}, flash holds {computed:08x} (blob corrupted)"
            ),
            ImageTooSmall { needed, len } => write!(
                f,
                "flash image too small: header and blob need {needed} bytes, the image has {len}"
            ),
            EmptyBlob => write!(f, "the blob is empty"),
        }
    }
}

/// The parsed boot header (smoltcp's `Repr`): plain values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BootHeader {
    /// Bytes of the partition the image was made for.
    pub image_len: u32,
    /// Blob offset in the image.
    pub blob_offset: u32,
    /// Blob length.
    pub blob_len: u32,
    /// CRC-32 of the blob.
    pub blob_crc: u32,
    /// CRC-32 of the header bytes `0..28`.
    pub header_crc: u32,
}

impl BootHeader {
    /// The header for `blob_len` bytes of blob with CRC `blob_crc` in an image
    /// of `image_len` bytes, blob at [`BLOB_OFFSET`].
    pub fn new(image_len: u32, blob_len: u32, blob_crc: u32) -> BootHeader {
        let mut h = BootHeader {
            image_len,
            blob_offset: BLOB_OFFSET as u32,
            blob_len,
            blob_crc,
            header_crc: 0,
        };
        let mut b = [0u8; HEADER_LEN];
        h.emit(&mut b);
        h.header_crc = le32(&b, hdr::HEADER_CRC);
        h
    }

    /// Write the header (with its CRC, computed here) into `out[..HEADER_LEN]`.
    /// `out` must be at least [`HEADER_LEN`] bytes.
    pub fn emit(&self, out: &mut [u8]) {
        let b = &mut out[..HEADER_LEN];
        b[hdr::MAGIC..hdr::MAGIC + 4].copy_from_slice(&MAGIC);
        b[hdr::VERSION..hdr::VERSION + 2].copy_from_slice(&VERSION.to_le_bytes());
        b[hdr::HEADER_LEN..hdr::HEADER_LEN + 2].copy_from_slice(&(HEADER_LEN as u16).to_le_bytes());
        put32(b, hdr::IMAGE_LEN, self.image_len);
        put32(b, hdr::BLOB_OFFSET, self.blob_offset);
        put32(b, hdr::BLOB_LEN, self.blob_len);
        put32(b, hdr::BLOB_CRC, self.blob_crc);
        put32(b, hdr::RESERVED, 0);
        let crc = CRC.checksum(&b[..hdr::HEADER_CRC]);
        put32(b, hdr::HEADER_CRC, crc);
    }
}

fn le32(b: &[u8], at: usize) -> u32 {
    let mut w = [0u8; 4];
    w.copy_from_slice(&b[at..at + 4]);
    u32::from_le_bytes(w)
}

fn put32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

/// A checked flash image: header valid, blob inside the image, blob CRC right.
#[derive(Clone, Copy, Debug)]
pub struct FlashImage<'a> {
    header: BootHeader,
    blob: &'a [u8],
}

impl<'a> FlashImage<'a> {
    /// Check `image` (the whole partition). Order: length, erased, magic,
    /// version, header length, header CRC, reserved, image length, blob
    /// offset and length, blob CRC. The blob's own format is not read here.
    pub fn parse(image: &'a [u8]) -> Result<FlashImage<'a>, FlashError> {
        let Some(h) = image.get(..HEADER_LEN) else {
            return Err(FlashError::TooShort { len: image.len() });
        };
        if h.iter().all(|&b| b == ERASED) {
            return Err(FlashError::Erased);
        }
        let mut found = [0u8; 4];
        found.copy_from_slice(&h[hdr::MAGIC..hdr::MAGIC + 4]);
        if found != MAGIC {
            return Err(FlashError::BadMagic { found });
        }
        let version = u16::from_le_bytes([h[hdr::VERSION], h[hdr::VERSION + 1]]);
        if version != VERSION {
            return Err(FlashError::UnsupportedVersion { found: version });
        }
        let hlen = u16::from_le_bytes([h[hdr::HEADER_LEN], h[hdr::HEADER_LEN + 1]]);
        if usize::from(hlen) != HEADER_LEN {
            return Err(FlashError::BadHeaderLen { found: hlen });
        }
        let stored = le32(h, hdr::HEADER_CRC);
        let computed = CRC.checksum(&h[..hdr::HEADER_CRC]);
        if stored != computed {
            return Err(FlashError::HeaderCrc { stored, computed });
        }
        let reserved = le32(h, hdr::RESERVED);
        if reserved != 0 {
            return Err(FlashError::ReservedNotZero { found: reserved });
        }
        let header = BootHeader {
            image_len: le32(h, hdr::IMAGE_LEN),
            blob_offset: le32(h, hdr::BLOB_OFFSET),
            blob_len: le32(h, hdr::BLOB_LEN),
            blob_crc: le32(h, hdr::BLOB_CRC),
            header_crc: stored,
        };
        if (header.image_len as usize) > image.len() {
            return Err(FlashError::ImageTruncated {
                stated: header.image_len,
                len: image.len(),
            });
        }
        let off = header.blob_offset as usize;
        if off % BLOB_ALIGN != 0 || off < HEADER_LEN {
            return Err(FlashError::BadBlobOffset {
                offset: header.blob_offset,
            });
        }
        let end = off.checked_add(header.blob_len as usize);
        let blob = match end {
            Some(end) if header.blob_len > 0 && end <= header.image_len as usize => {
                &image[off..end]
            }
            _ => {
                return Err(FlashError::BadBlobLen {
                    offset: header.blob_offset,
                    len: header.blob_len,
                    image_len: header.image_len,
                })
            }
        };
        let computed = CRC.checksum(blob);
        if computed != header.blob_crc {
            return Err(FlashError::BlobCrc {
                stored: header.blob_crc,
                computed,
            });
        }
        Ok(FlashImage { header, blob })
    }

    /// The boot header.
    pub fn header(&self) -> &BootHeader {
        &self.header
    }

    /// The blob bytes (CRC checked, format not yet).
    pub fn blob(&self) -> &'a [u8] {
        self.blob
    }
}

/// Lay out a flash image of `out.len()` bytes holding `blob`: header at 0,
/// blob at [`BLOB_OFFSET`], every other byte erased. No allocation. Returns the
/// header written. `a3 flash` uses `out.len() == FLASH_SIZE`.
pub fn write_image(blob: &[u8], out: &mut [u8]) -> Result<BootHeader, FlashError> {
    if blob.is_empty() {
        return Err(FlashError::EmptyBlob);
    }
    let needed = BLOB_OFFSET.saturating_add(blob.len());
    if needed > out.len() || u32::try_from(out.len()).is_err() {
        return Err(FlashError::ImageTooSmall {
            needed,
            len: out.len(),
        });
    }
    out.fill(ERASED);
    let header = BootHeader::new(out.len() as u32, blob.len() as u32, CRC.checksum(blob));
    header.emit(out);
    out[BLOB_OFFSET..needed].copy_from_slice(blob);
    Ok(header)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(blob: &[u8], len: usize) -> [u8; 1024] {
        let mut out = [0u8; 1024];
        write_image(blob, &mut out[..len]).unwrap();
        out
    }

    #[test]
    fn a_written_image_parses_back_to_its_blob() {
        let blob = [7u8; 100];
        let img = image(&blob, 1024);
        let f = FlashImage::parse(&img).unwrap();
        assert_eq!(f.blob(), &blob[..]);
        assert_eq!(f.header().blob_offset as usize, BLOB_OFFSET);
        assert_eq!(f.header().image_len, 1024);
        assert!(img[HEADER_LEN..BLOB_OFFSET].iter().all(|&b| b == ERASED));
        assert!(img[BLOB_OFFSET + 100..].iter().all(|&b| b == ERASED));
    }

    #[test]
    fn every_single_bit_flip_in_header_or_blob_is_refused() {
        let blob = [0x5Au8; 64];
        let img = image(&blob, 512);
        for byte in (0..HEADER_LEN).chain(BLOB_OFFSET..BLOB_OFFSET + 64) {
            for bit in 0..8 {
                let mut bad = img;
                bad[byte] ^= 1 << bit;
                assert!(
                    FlashImage::parse(&bad[..512]).is_err(),
                    "flip at {byte}.{bit} accepted"
                );
            }
        }
    }

    #[test]
    fn each_failure_has_its_own_variant() {
        let blob = [1u8; 32];
        let img = image(&blob, 512);
        assert_eq!(
            FlashImage::parse(&img[..10]).unwrap_err(),
            FlashError::TooShort { len: 10 }
        );
        assert_eq!(
            FlashImage::parse(&[ERASED; 64]).unwrap_err(),
            FlashError::Erased
        );
        let mut bad = img;
        bad[0] = b'X';
        assert!(matches!(
            FlashImage::parse(&bad).unwrap_err(),
            FlashError::BadMagic { .. }
        ));
        assert!(matches!(
            FlashImage::parse(&img[..300]).unwrap_err(),
            FlashError::ImageTruncated {
                stated: 512,
                len: 300
            }
        ));
        // A header with a valid CRC but fields out of range.
        let mut h = BootHeader::new(512, 32, CRC.checksum(&blob));
        h.blob_offset = 40;
        let mut bad = img;
        h.emit(&mut bad);
        assert_eq!(
            FlashImage::parse(&bad).unwrap_err(),
            FlashError::BadBlobOffset { offset: 40 }
        );
        let h = BootHeader::new(512, 400, CRC.checksum(&blob));
        h.emit(&mut bad);
        assert!(matches!(
            FlashImage::parse(&bad).unwrap_err(),
            FlashError::BadBlobLen { len: 400, .. }
        ));
        let mut bad = img;
        bad[BLOB_OFFSET] ^= 1;
        assert!(matches!(
            FlashImage::parse(&bad).unwrap_err(),
            FlashError::BlobCrc { .. }
        ));
        let mut bad = img;
        bad[hdr::VERSION] = 9;
        assert!(matches!(
            FlashImage::parse(&bad).unwrap_err(),
            FlashError::HeaderCrc { .. } | FlashError::UnsupportedVersion { found: 9 }
        ));
    }

    #[test]
    fn writing_refuses_an_image_too_small_or_an_empty_blob() {
        let mut out = [0u8; 300];
        assert_eq!(
            write_image(&[1u8; 64], &mut out).unwrap_err(),
            FlashError::ImageTooSmall {
                needed: BLOB_OFFSET + 64,
                len: 300
            }
        );
        assert_eq!(
            write_image(&[], &mut out).unwrap_err(),
            FlashError::EmptyBlob
        );
    }
}
