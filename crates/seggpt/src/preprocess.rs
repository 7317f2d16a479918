//! SegGPT's exact pre- and post-processing, as the Hugging Face PIL image processor
//! (`SegGptImageProcessorPil`) and `post_process_semantic_segmentation` do it.
//!
//! - Images: resized to 448x448 with PIL's bicubic resampling (Pillow `ImagingResample`:
//!   separable passes, horizontal first, support scaled by the downscale factor, coefficients
//!   in 22-bit fixed point, 8-bit rounding after each pass), then /255 and ImageNet-normalised.
//! - Masks: class indices to palette colours (HF `build_palette`), resized with PIL's nearest
//!   (source = floor((x + 0.5) * in / out)), then normalised like images.
//! - Predictions: the bottom half (the target), de-normalised (x * std + mean) * 255 clipped
//!   to [0, 255], resized to the target size with torch's legacy nearest
//!   (source = floor(x * (in / out)) in f32), and each pixel takes the palette index of the
//!   nearest colour (first on ties).
//!
//! Invariant: tensors are channel-first f32, [3, 448, 448].

/// The model's input side.
pub const SIDE: usize = 448;
/// ImageNet mean.
pub const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet standard deviation.
pub const STD: [f32; 3] = [0.229, 0.224, 0.225];

/// HF `build_palette(num_labels)`: index 0 is black, index k+1 the k-th colour.
pub fn palette(num_labels: usize) -> Vec<[u8; 3]> {
    let base = (num_labels as f64).powf(1.0 / 3.0) as usize + 1;
    let margin = 256 / base;
    let mut out = vec![[0u8, 0, 0]];
    for loc in 0..num_labels {
        let r = loc / (base * base);
        let g = (loc % (base * base)) / base;
        let b = loc % base;
        out.push([(255 - r * margin) as u8, (255 - g * margin) as u8, (255 - b * margin) as u8]);
    }
    out
}

fn bicubic(x: f64) -> f64 {
    let a = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * a
    } else {
        0.0
    }
}

const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Pillow's `precompute_coeffs` + `normalize_coeffs_8bpc`: per output pixel (xmin, taps).
fn coeffs(in_size: usize, out_size: usize) -> (usize, Vec<(usize, Vec<i32>)>) {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = 2.0 * filterscale;
    let ksize = support.ceil() as usize * 2 + 1;
    let mut out = Vec::with_capacity(out_size);
    for xx in 0..out_size {
        let center = (xx as f64 + 0.5) * scale;
        let ss = 1.0 / filterscale;
        // C casts truncate toward zero.
        let xmin = ((center - support + 0.5) as i64).max(0) as usize;
        let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize;
        let n = xmax.saturating_sub(xmin);
        let mut k: Vec<f64> = (0..n).map(|x| bicubic((x as f64 + xmin as f64 - center + 0.5) * ss)).collect();
        let ww: f64 = k.iter().sum();
        if ww != 0.0 {
            for v in &mut k {
                *v /= ww;
            }
        }
        let fixed = k
            .iter()
            .map(|&v| if v < 0.0 { (-0.5 + v * (1u64 << PRECISION_BITS) as f64) as i32 } else { (0.5 + v * (1u64 << PRECISION_BITS) as f64) as i32 })
            .collect();
        out.push((xmin, fixed));
    }
    (ksize, out)
}

fn clip8(v: i64) -> u8 {
    (v >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resize interleaved RGB8 `src` (w x h) to ow x oh with PIL's bicubic filter.
pub fn resize_bicubic(src: &[u8], w: usize, h: usize, ow: usize, oh: usize) -> Vec<u8> {
    let mut cur = src.to_vec();
    let (mut cw, ch) = (w, h);
    if ow != w {
        let (_, cs) = coeffs(w, ow);
        let mut out = vec![0u8; ow * ch * 3];
        for y in 0..ch {
            for (xx, (xmin, k)) in cs.iter().enumerate() {
                for c in 0..3 {
                    let mut ss: i64 = 1 << (PRECISION_BITS - 1);
                    for (x, &kv) in k.iter().enumerate() {
                        ss += cur[(y * cw + xmin + x) * 3 + c] as i64 * kv as i64;
                    }
                    out[(y * ow + xx) * 3 + c] = clip8(ss);
                }
            }
        }
        cur = out;
        cw = ow;
    }
    if oh != h {
        let (_, cs) = coeffs(h, oh);
        let mut out = vec![0u8; cw * oh * 3];
        for (yy, (ymin, k)) in cs.iter().enumerate() {
            for x in 0..cw {
                for c in 0..3 {
                    let mut ss: i64 = 1 << (PRECISION_BITS - 1);
                    for (y, &kv) in k.iter().enumerate() {
                        ss += cur[((ymin + y) * cw + x) * 3 + c] as i64 * kv as i64;
                    }
                    out[(yy * cw + x) * 3 + c] = clip8(ss);
                }
            }
        }
        cur = out;
    }
    cur
}

/// Resize interleaved RGB8 with PIL's nearest neighbour.
pub fn resize_nearest(src: &[u8], w: usize, h: usize, ow: usize, oh: usize) -> Vec<u8> {
    let (sx, sy) = (w as f64 / ow as f64, h as f64 / oh as f64);
    let mut out = vec![0u8; ow * oh * 3];
    for y in 0..oh {
        let yi = (((y as f64 + 0.5) * sy) as usize).min(h - 1);
        for x in 0..ow {
            let xi = (((x as f64 + 0.5) * sx) as usize).min(w - 1);
            out[(y * ow + x) * 3..(y * ow + x) * 3 + 3].copy_from_slice(&src[(yi * w + xi) * 3..(yi * w + xi) * 3 + 3]);
        }
    }
    out
}

/// Interleaved RGB8 (448 x 448) to normalised CHW f32.
pub fn normalise(rgb: &[u8]) -> Vec<f32> {
    let n = SIDE * SIDE;
    let mut out = vec![0f32; 3 * n];
    for i in 0..n {
        for c in 0..3 {
            out[c * n + i] = (rgb[i * 3 + c] as f32 * (1.0 / 255.0) - MEAN[c]) / STD[c];
        }
    }
    out
}

/// An image (interleaved RGB8, w x h) as the model's input tensor.
pub fn image_tensor(rgb: &[u8], w: usize, h: usize) -> Vec<f32> {
    normalise(&resize_bicubic(rgb, w, h, SIDE, SIDE))
}

/// A mask of palette indices (w x h) as the model's prompt-mask tensor.
pub fn mask_tensor(indices: &[u8], w: usize, h: usize, palette: &[[u8; 3]]) -> Vec<f32> {
    let rgb: Vec<u8> = indices.iter().flat_map(|&i| palette[i as usize]).collect();
    normalise(&resize_nearest(&rgb, w, h, SIDE, SIDE))
}

/// Decode the bottom half of a prediction (CHW f32, [3, 448, 448]) to palette indices at
/// the target size `tw x th`.
pub fn decode(bottom: &[f32], tw: usize, th: usize, palette: &[[u8; 3]]) -> Vec<u8> {
    let n = SIDE * SIDE;
    let colour = |i: usize, c: usize| -> f32 { ((bottom[c * n + i] * STD[c] + MEAN[c]) * 255.0).clamp(0.0, 255.0) };
    let idx = |out: usize, inp: usize, o: usize| -> usize {
        if out == inp {
            o
        } else {
            let scale = inp as f32 / out as f32;
            ((o as f32 * scale).floor() as usize).min(inp - 1)
        }
    };
    let pal: Vec<[f32; 3]> = palette.iter().map(|p| [p[0] as f32, p[1] as f32, p[2] as f32]).collect();
    let mut out = vec![0u8; tw * th];
    for y in 0..th {
        let yi = idx(th, SIDE, y);
        for x in 0..tw {
            let xi = idx(tw, SIDE, x);
            let i = yi * SIDE + xi;
            let v = [colour(i, 0), colour(i, 1), colour(i, 2)];
            let mut best = (f32::INFINITY, 0usize);
            for (k, p) in pal.iter().enumerate() {
                let d = (v[0] - p[0]).powi(2) + (v[1] - p[1]).powi(2) + (v[2] - p[2]).powi(2);
                if d < best.0 {
                    best = (d, k);
                }
            }
            out[y * tw + x] = best.1 as u8;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn palette_matches_hf_build_palette() {
        let p = palette(9);
        // base = int(9 ** (1/3)) + 1 = 3, margin = 85.
        assert_eq!(p.len(), 10);
        assert_eq!(p[0], [0, 0, 0]);
        assert_eq!(p[1], [255, 255, 255]);
        assert_eq!(p[2], [255, 255, 170]);
        assert_eq!(p[4], [255, 170, 255]);
        assert_eq!(p[9], [255, 85, 85]);
    }

    #[test]
    fn identity_resize_is_exact_and_constant_images_stay_constant() {
        let img: Vec<u8> = (0..(20 * 10 * 3)).map(|i| (i * 7 % 251) as u8).collect();
        assert_eq!(resize_bicubic(&img, 20, 10, 20, 10), img);
        let flat = vec![77u8; 64 * 48 * 3];
        assert!(resize_bicubic(&flat, 64, 48, 448, 448).iter().all(|&v| v == 77));
        assert!(resize_bicubic(&flat, 64, 48, 13, 7).iter().all(|&v| v == 77));
    }
}
