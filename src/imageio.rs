//! PNG and NumPy .npy encoding for views and index maps, PNG decoding for prompt masks.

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

/// A decoded 8-bit image.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// 1 (gray) or 3 (RGB) channels.
    pub channels: u8,
    /// Row-major samples.
    pub data: Vec<u8>,
}

/// Decode an 8-bit grayscale, gray+alpha, RGB or RGBA PNG (alpha dropped, palette expanded).
pub fn decode_png(bytes: &[u8]) -> Result<Image> {
    let mut dec = png::Decoder::new(std::io::Cursor::new(bytes));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec.read_info().context("not a PNG image")?;
    let (w, h) = (reader.info().width, reader.info().height);
    if (w as u64) * (h as u64) > 100_000_000 {
        bail!("image of {w}x{h} pixels is too large");
    }
    let mut buf = vec![0; reader.output_buffer_size().context("image too large")?];
    let info = reader.next_frame(&mut buf).context("corrupt PNG data")?;
    buf.truncate(info.buffer_size());
    let (channels, data) = match info.color_type {
        png::ColorType::Grayscale => (1, buf),
        png::ColorType::GrayscaleAlpha => (1, buf.chunks_exact(2).map(|c| c[0]).collect()),
        png::ColorType::Rgb => (3, buf),
        png::ColorType::Rgba => (3, buf.chunks_exact(4).flat_map(|c| [c[0], c[1], c[2]]).collect()),
        png::ColorType::Indexed => bail!("indexed PNG was not expanded"),
    };
    Ok(Image { width: w, height: h, channels, data })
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

/// Parse our own .npy (int32, C order, 2-D) back into (height, width, data).
pub fn decode_npy_i32(b: &[u8]) -> Option<(u32, u32, Vec<i32>)> {
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return None;
    }
    let hl = u16::from_le_bytes([b[8], b[9]]) as usize;
    let header = std::str::from_utf8(b.get(10..10 + hl)?).ok()?;
    if !header.contains("'<i4'") {
        return None;
    }
    let shape = header.split("'shape': (").nth(1)?.split(')').next()?;
    let dims: Vec<u32> = shape.split(',').filter_map(|s| s.trim().parse().ok()).collect();
    let [h, w] = dims[..] else { return None };
    let data: Vec<i32> = b.get(10 + hl..)?.chunks_exact(4).map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    (data.len() == (h * w) as usize).then_some((h, w, data))
}

#[cfg(test)]
mod tests {
    #[test]
    fn npy_round_trip() {
        let b = super::encode_npy_i32(2, 3, &[1, -1, 2, 3, 4, 5]);
        assert_eq!(super::decode_npy_i32(&b), Some((2, 3, vec![1, -1, 2, 3, 4, 5])));
        assert_eq!(super::decode_npy_i32(b"nope"), None);
    }

    use super::*;

    #[test]
    fn png_round_trip_gray_and_rgb() {
        let gray: Vec<u8> = (0..12).collect();
        let img = decode_png(&encode_png(4, 3, 1, &gray).unwrap()).unwrap();
        assert_eq!((img.width, img.height, img.channels), (4, 3, 1));
        assert_eq!(img.data, gray);
        let rgb: Vec<u8> = (0..36).collect();
        assert_eq!(decode_png(&encode_png(4, 3, 3, &rgb).unwrap()).unwrap().data, rgb);
        assert!(decode_png(b"not a png").is_err());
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
