//! The flash image: what `a3 flash` writes and what the firmware boots from.
//!
//! A fixed-size image ([`FLASH_SIZE`] = 2 MiB, the controller's model
//! partition) of NOR flash, erased = `0xFF`. A boot header at offset 0 says
//! where the model blob is and which blob it is; the blob itself sits at
//! [`BLOB_OFFSET`] (16-byte aligned, so the runtime reads weights in place).
//! Everything that is neither header nor blob stays erased.
//!
//! Boot header, format [`VERSION`] = 2, all integers little-endian ([`hdr`]
//! holds the offsets):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `"A3FL"` |
//! | 4 | 2 | `u16` format version = 2 |
//! | 6 | 2 | `u16` header length = 32 |
//! | 8 | 4 | `u32` image length (bytes of the partition the image was made for) |
//! | 12 | 4 | `u32` blob offset, a multiple of 16, ≥ 32 |
//! | 16 | 4 | `u32` blob length, ≥ 4 (the blob ends in its own 4-byte CRC) |
//! | 20 | 4 | `u32` blob CRC: CRC-32 of the blob bytes `0..blob_len − 4` (without its trailer) |
//! | 24 | 4 | reserved, `0` |
//! | 28 | 4 | `u32` CRC-32 of header bytes `0..28` |
//!
//! CRC-32 is the blob's own (ISO-HDLC, = zlib): [`a3rnn_runtime::blob::CRC`].
//!
//! # Why the blob CRC leaves the trailer out (v2)
//! Version 1 stored the CRC of the whole blob, trailer included. A blob ends
//! in the CRC of the bytes before it, and the CRC-32 of any bytes followed by
//! their own CRC is one constant (the residue, [`V1_RESIDUE`]): every valid
//! blob gave the same field, two models of one length the same header, and a
//! blob written over another booted with the header unchanged. v2 stores the
//! CRC of the blob without its trailer, which for a valid blob *is* the value
//! in the trailer: the model's identity, the number `a3 inspect` and the
//! firmware's hello show, so an image and a blob are matched by one number.
//! It is computed over the bytes rather than copied from the trailer, so the
//! flash layer checks "these bytes are the blob the header names" without
//! trusting the trailer, and comparing with the trailer tells a corrupted
//! blob ([`FlashError::BlobCrc`]) from another valid one
//! ([`FlashError::BlobSwapped`]).
//!
//! [`FlashImage::parse`] checks the header only as far as its own fields go
//! (it reads no blob field but the trailer); boot then hands the blob bytes
//! to `Blob::parse`, which checks format version, config and capacities.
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
/// 2: the blob CRC leaves the blob's trailer out (see the module docs); a
/// version 1 image is refused ([`FlashError::UnsupportedVersion`]).
pub const VERSION: u16 = 2;
/// What version 1 stored as the blob CRC of every valid blob: the CRC-32 of
/// any bytes followed by their own CRC (little-endian) is this constant.
pub const V1_RESIDUE: u32 = 0x2144_DF1C;
/// Bytes of the boot header.
pub const HEADER_LEN: usize = 32;
/// Where `write_image` puts the blob (one 256-byte flash page after the header).
pub const BLOB_OFFSET: usize = 256;
/// Alignment of the blob inside the image (the runtime's blob alignment).
pub const BLOB_ALIGN: usize = a3rnn_runtime::blob::layout::ALIGN;
/// Bytes of the CRC trailer every blob ends in (the runtime's).
pub const BLOB_TRAILER_LEN: usize = a3rnn_runtime::blob::layout::CRC_LEN;

const _: () = assert!(BLOB_OFFSET.is_multiple_of(BLOB_ALIGN) && BLOB_OFFSET >= HEADER_LEN);
const _: () = assert!(BLOB_TRAILER_LEN == 4);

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
    /// Blob CRC (of the blob without its trailer).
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
    /// The blob length is shorter than a blob's CRC trailer (parsing: the
    /// header's field; writing: the blob given).
    BlobTooShort {
        /// The length.
        len: u32,
    },
    /// The blob runs past the image.
    BadBlobLen {
        /// Blob offset.
        offset: u32,
        /// Blob length.
        len: u32,
        /// Image length.
        image_len: u32,
    },
    /// The blob's bytes do not match its own CRC trailer: corrupted (parsing),
    /// or not a blob (writing).
    BlobCrc {
        /// CRC in the blob's trailer.
        stored: u32,
        /// CRC of the blob bytes before the trailer.
        computed: u32,
    },
    /// The blob is intact (its bytes match its trailer) but is not the blob
    /// the boot header names: another blob was written over the image's.
    BlobSwapped {
        /// The blob CRC the header names.
        header: u32,
        /// The CRC of the blob in flash.
        blob: u32,
    },
    /// The output buffer cannot hold header, padding and blob (writing only).
    ImageTooSmall {
        /// Bytes the image needs.
        needed: usize,
        /// Bytes the buffer has.
        len: usize,
    },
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
                "boot header format version {found}, this firmware reads only version {VERSION}{}; re-run `a3 flash` to rewrite the image",
                if found < VERSION { " (older headers do not identify their blob)" } else { "" }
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
            BlobTooShort { len } => write!(
                f,
                "blob length {len} is shorter than the {BLOB_TRAILER_LEN}-byte CRC every blob ends in"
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
                "blob CRC mismatch: its trailer says {stored:08x}, its bytes give {computed:08x} (blob corrupted); re-run `a3 flash`"
            ),
            BlobSwapped { header, blob } => write!(
                f,
                "the blob in flash (crc {blob:08x}) is not the one the boot header names (crc {header:08x}): another blob was written over the image; flash it with `a3 flash`"
            ),
            ImageTooSmall { needed, len } => write!(
                f,
                "flash image too small: header and blob need {needed} bytes, the image has {len}"
            ),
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
    /// CRC-32 of the blob without its trailer (= the value in the trailer:
    /// the model's own CRC).
    pub blob_crc: u32,
    /// CRC-32 of the header bytes `0..28`.
    pub header_crc: u32,
}

impl BootHeader {
    /// The header for `blob_len` bytes of blob with CRC `blob_crc` (of its
    /// bytes without the trailer, [`blob_crc`]) in an image of `image_len`
    /// bytes, blob at [`BLOB_OFFSET`].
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

/// The header's blob CRC of `blob`: the CRC-32 of its bytes without the
/// trailer, and what the trailer holds; `None` if `blob` is shorter than a
/// trailer. Equal for a blob that is intact.
pub fn blob_crc(blob: &[u8]) -> Option<(u32, u32)> {
    let at = blob.len().checked_sub(BLOB_TRAILER_LEN)?;
    let trailer: [u8; 4] = blob.get(at..)?.try_into().ok()?;
    Some((CRC.checksum(blob.get(..at)?), u32::from_le_bytes(trailer)))
}

fn le32(b: &[u8], at: usize) -> u32 {
    let mut w = [0u8; 4];
    w.copy_from_slice(&b[at..at + 4]);
    u32::from_le_bytes(w)
}

fn put32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

/// A checked flash image: header valid, blob inside the image, intact, and the
/// one the header names.
#[derive(Clone, Copy, Debug)]
pub struct FlashImage<'a> {
    header: BootHeader,
    blob: &'a [u8],
}

impl<'a> FlashImage<'a> {
    /// Check `image` (the whole partition). Order: length, erased, magic,
    /// version, header length, header CRC, reserved, image length, blob
    /// offset and length, blob CRC against its trailer (corrupted), then
    /// against the header (another blob). The blob's format is not read here.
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
        if !off.is_multiple_of(BLOB_ALIGN) || off < HEADER_LEN {
            return Err(FlashError::BadBlobOffset {
                offset: header.blob_offset,
            });
        }
        if (header.blob_len as usize) < BLOB_TRAILER_LEN {
            return Err(FlashError::BlobTooShort {
                len: header.blob_len,
            });
        }
        let blob = match off.checked_add(header.blob_len as usize) {
            Some(end) if end <= header.image_len as usize => image.get(off..end),
            _ => None,
        };
        let Some(blob) = blob else {
            return Err(FlashError::BadBlobLen {
                offset: header.blob_offset,
                len: header.blob_len,
                image_len: header.image_len,
            });
        };
        let Some((computed, stored)) = blob_crc(blob) else {
            return Err(FlashError::BlobTooShort {
                len: header.blob_len,
            });
        };
        // Trailer first: a blob that disagrees with itself is corrupted,
        // whatever the header says; an intact one the header does not name
        // was put there by something other than this header's `a3 flash`.
        if computed != stored {
            return Err(FlashError::BlobCrc { stored, computed });
        }
        if computed != header.blob_crc {
            return Err(FlashError::BlobSwapped {
                header: header.blob_crc,
                blob: computed,
            });
        }
        Ok(FlashImage { header, blob })
    }

    /// The boot header.
    pub fn header(&self) -> &BootHeader {
        &self.header
    }

    /// The blob bytes (intact and the header's, format not yet checked).
    pub fn blob(&self) -> &'a [u8] {
        self.blob
    }
}

/// Lay out a flash image of `out.len()` bytes holding `blob`: header at 0,
/// blob at [`BLOB_OFFSET`], every other byte erased. No allocation. Returns the
/// header written. `a3 flash` uses `out.len() == FLASH_SIZE`. A blob whose
/// bytes do not match its own CRC trailer is refused ([`FlashError::BlobCrc`]),
/// so every image written here passes [`FlashImage::parse`]; nothing is
/// written on a refusal.
pub fn write_image(blob: &[u8], out: &mut [u8]) -> Result<BootHeader, FlashError> {
    let Some((crc, stored)) = blob_crc(blob) else {
        return Err(FlashError::BlobTooShort {
            len: u32::try_from(blob.len()).unwrap_or(u32::MAX),
        });
    };
    if crc != stored {
        return Err(FlashError::BlobCrc {
            stored,
            computed: crc,
        });
    }
    let needed = BLOB_OFFSET.saturating_add(blob.len());
    if needed > out.len() || u32::try_from(out.len()).is_err() {
        return Err(FlashError::ImageTooSmall {
            needed,
            len: out.len(),
        });
    }
    out.fill(ERASED);
    let header = BootHeader::new(out.len() as u32, blob.len() as u32, crc);
    header.emit(out);
    out[BLOB_OFFSET..needed].copy_from_slice(blob);
    Ok(header)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec::Vec;

    /// What the flash layer sees of a blob: `len − 4` bytes of `fill`, then
    /// their CRC (little-endian), as every model blob ends.
    fn fake_blob(fill: u8, len: usize) -> Vec<u8> {
        let mut b = std::vec![fill; len - BLOB_TRAILER_LEN];
        let crc = CRC.checksum(&b);
        b.extend_from_slice(&crc.to_le_bytes());
        b
    }

    fn image(blob: &[u8], len: usize) -> [u8; 1024] {
        let mut out = [0u8; 1024];
        write_image(blob, &mut out[..len]).unwrap();
        out
    }

    /// A version 1 image of `blob`: v1 stored the CRC of the whole blob,
    /// trailer included (the residue), under version 1.
    fn v1_image(blob: &[u8], len: usize) -> [u8; 1024] {
        let mut img = image(blob, len);
        img[hdr::VERSION..hdr::VERSION + 2].copy_from_slice(&1u16.to_le_bytes());
        put32(&mut img, hdr::BLOB_CRC, CRC.checksum(blob));
        let crc = CRC.checksum(&img[..hdr::HEADER_CRC]);
        put32(&mut img, hdr::HEADER_CRC, crc);
        img
    }

    #[test]
    fn a_written_image_parses_back_to_its_blob() {
        let blob = fake_blob(7, 100);
        let img = image(&blob, 1024);
        let f = FlashImage::parse(&img).unwrap();
        assert_eq!(f.blob(), &blob[..]);
        assert_eq!(f.header().blob_offset as usize, BLOB_OFFSET);
        assert_eq!(f.header().image_len, 1024);
        assert_eq!(f.header().blob_crc, CRC.checksum(&blob[..96]));
        assert_eq!(img[hdr::VERSION], 2);
        assert!(img[HEADER_LEN..BLOB_OFFSET].iter().all(|&b| b == ERASED));
        assert!(img[BLOB_OFFSET + 100..].iter().all(|&b| b == ERASED));
    }

    #[test]
    fn the_header_crc_of_two_different_blobs_of_one_length_differs() {
        let (a, b) = (fake_blob(1, 64), fake_blob(2, 64));
        let (ha, hb) = (
            write_image(&a, &mut [0u8; 512]).unwrap(),
            write_image(&b, &mut [0u8; 512]).unwrap(),
        );
        assert_ne!(ha.blob_crc, hb.blob_crc);
        assert_ne!(ha, hb);
        // The field is the blob's own CRC, the one its trailer (and `a3
        // inspect`, and the hello) shows.
        assert_eq!(ha.blob_crc.to_le_bytes(), a[60..]);
        // The same blob gives the same header: the field names the blob.
        assert_eq!(write_image(&a, &mut [0u8; 512]).unwrap(), ha);
        // Negative twin: v1's rule, the CRC over the blob with its trailer,
        // is the same constant for both, which is why v2 exists.
        assert_eq!(CRC.checksum(&a), V1_RESIDUE);
        assert_eq!(CRC.checksum(&b), V1_RESIDUE);
    }

    #[test]
    fn a_blob_swapped_into_an_image_is_refused_as_another_blob() {
        let (a, b) = (fake_blob(1, 64), fake_blob(2, 64));
        let mut img = image(&a, 512);
        assert!(FlashImage::parse(&img[..512]).is_ok());
        // Another intact blob of the same length written over the image's.
        img[BLOB_OFFSET..BLOB_OFFSET + 64].copy_from_slice(&b);
        let e = FlashImage::parse(&img[..512]).unwrap_err();
        assert_eq!(
            e,
            FlashError::BlobSwapped {
                header: CRC.checksum(&a[..60]),
                blob: CRC.checksum(&b[..60]),
            }
        );
        let why = std::format!("{e}");
        assert!(
            why.contains("not the one the boot header names") && why.contains("a3 flash"),
            "{why}"
        );
        // Negative twin: a damaged blob (trailer no longer matching) is
        // corrupted, not another blob.
        img[BLOB_OFFSET + 3] ^= 0x40;
        assert!(matches!(
            FlashImage::parse(&img[..512]).unwrap_err(),
            FlashError::BlobCrc { .. }
        ));
    }

    #[test]
    fn a_version_1_image_is_refused_naming_both_versions() {
        let blob = fake_blob(9, 80);
        let old = v1_image(&blob, 512);
        let e = FlashImage::parse(&old[..512]).unwrap_err();
        assert_eq!(e, FlashError::UnsupportedVersion { found: 1 });
        let why = std::format!("{e}");
        assert!(
            why.contains("version 1") && why.contains("version 2") && why.contains("a3 flash"),
            "{why}"
        );
        // Negative twin: the same image relabelled as version 2 (header CRC
        // made right) still does not name its blob: refused as another blob.
        let mut relabelled = old;
        relabelled[hdr::VERSION] = 2;
        let crc = CRC.checksum(&relabelled[..hdr::HEADER_CRC]);
        put32(&mut relabelled, hdr::HEADER_CRC, crc);
        assert!(matches!(
            FlashImage::parse(&relabelled[..512]).unwrap_err(),
            FlashError::BlobSwapped {
                header: V1_RESIDUE,
                ..
            }
        ));
        // And the v2 image of that blob boots.
        assert!(FlashImage::parse(&image(&blob, 512)[..512]).is_ok());
    }

    #[test]
    fn every_single_bit_flip_in_header_or_blob_is_refused() {
        let blob = fake_blob(0x5A, 64);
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
        let blob = fake_blob(1, 32);
        let img = image(&blob, 512);
        let crc = CRC.checksum(&blob[..28]);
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
        let mut h = BootHeader::new(512, 32, crc);
        h.blob_offset = 40;
        let mut bad = img;
        h.emit(&mut bad);
        assert_eq!(
            FlashImage::parse(&bad).unwrap_err(),
            FlashError::BadBlobOffset { offset: 40 }
        );
        let h = BootHeader::new(512, 400, crc);
        h.emit(&mut bad);
        assert!(matches!(
            FlashImage::parse(&bad).unwrap_err(),
            FlashError::BadBlobLen { len: 400, .. }
        ));
        // A length of 0 (or below a trailer) is too short, not "does not fit".
        for len in [0, 3] {
            BootHeader::new(512, len, crc).emit(&mut bad);
            assert_eq!(
                FlashImage::parse(&bad).unwrap_err(),
                FlashError::BlobTooShort { len }
            );
        }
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
    fn writing_refuses_an_image_too_small_a_short_blob_or_a_broken_one() {
        let mut out = [0u8; 300];
        assert_eq!(
            write_image(&fake_blob(1, 64), &mut out).unwrap_err(),
            FlashError::ImageTooSmall {
                needed: BLOB_OFFSET + 64,
                len: 300
            }
        );
        assert_eq!(
            write_image(&[], &mut out).unwrap_err(),
            FlashError::BlobTooShort { len: 0 }
        );
        assert_eq!(
            write_image(&[1, 2, 3], &mut out).unwrap_err(),
            FlashError::BlobTooShort { len: 3 }
        );
        // Bytes that do not end in their own CRC are not a blob: an image of
        // them would never boot, so none is written.
        let mut broken = fake_blob(1, 32);
        broken[0] ^= 1;
        assert!(matches!(
            write_image(&broken, &mut out).unwrap_err(),
            FlashError::BlobCrc { .. }
        ));
        assert_eq!(out, [0u8; 300], "nothing written");
    }
}
