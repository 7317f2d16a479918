//! PNG and NumPy .npy encoding for views and index maps.

use anyhow::{bail, Context, Result};

/// Encode RGB8 (or gray8 when `channels` is 1) as PNG bytes. Deterministic for equal input.
pub fn encode_png(width: u32, height: u32, channels: u8, data: &[u8]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(match channels {
            1 => png::ColorType::Grayscale,
            3 => png::ColorType::Rgb,
            c => bail!("unsupported channel count {c}"),
        });
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().context("PNG header")?;
        w.write_image_data(data).context("PNG data")?;
    }
    Ok(out)
}

/// Encode a row-major int32 H x W array as NumPy .npy (version 1.0, little endian).
pub fn encode_npy_i32(height: u32, width: u32, data: &[i32]) -> Vec<u8> {
    assert_eq!(data.len(), (height * width) as usize);
    let dict = format!("{{'descr': '<i4', 'fortran_order': False, 'shape': ({height}, {width}), }}");
    // Magic (6) + version (2) + header length (2) + dict + padding + '\n' is a multiple of 64.
    let unpadded = 10 + dict.len() + 1;
    let pad = (64 - unpadded % 64) % 64;
    let header = format!("{dict}{}\n", " ".repeat(pad));
    let mut out = Vec::with_capacity(10 + header.len() + data.len() * 4);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_encodes_gray_and_rgb() {
        let gray: Vec<u8> = (0..12).collect();
        let png = encode_png(4, 3, 1, &gray).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        assert!(encode_png(4, 3, 3, &(0..36).collect::<Vec<u8>>()).is_ok());
        assert!(encode_png(4, 3, 2, &gray).is_err());
    }

    #[test]
    fn npy_header_is_aligned_and_parsable() {
        let b = encode_npy_i32(2, 3, &[-1, 0, 1, 2, 3, 4]);
        assert_eq!(&b[..6], b"\x93NUMPY");
        let hl = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hl) % 64, 0);
        let header = std::str::from_utf8(&b[10..10 + hl]).unwrap();
        assert!(header.contains("'shape': (2, 3)") && header.ends_with('\n'));
        assert_eq!(i32::from_le_bytes(b[10 + hl..14 + hl].try_into().unwrap()), -1);
    }
}
