//! Camera frames from ROS 2 image messages into stellar-data [`Image`]s (HWC `u8`).
//!
//! Raw `sensor_msgs/msg/Image` in `rgb8`, `bgr8`, `rgba8`, `bgra8` (to RGB, alpha dropped) or
//! `mono8` (one channel); `sensor_msgs/msg/CompressedImage` in JPEG (`zune-jpeg`, always
//! decoded to RGB) or PNG (`png`, 8-bit RGB or grey, alpha dropped). Depth images
//! (`compressedDepth`) are not camera observations and are refused. Errors name the field.

use std::io::Cursor;

use stellar_data::Image;
use stellar_ros2::{CompressedImage, DecodeError};

type Decoded<T> = std::result::Result<T, DecodeError>;

/// Upper bound on either side of a decoded frame: far above any robot camera, low enough that
/// a corrupt header cannot make the decoder allocate gigabytes.
const MAX_SIDE: usize = 8192;

/// A raw image's pixels as RGB (or grey for `mono8`), honouring the row `step`.
pub(crate) fn decode_raw(msg: &stellar_ros2::Image) -> Decoded<Image> {
    // (bytes per pixel, channels kept, index of R/G/B (or grey) within a pixel)
    let (bpp, order): (usize, &[usize]) = match msg.encoding.as_str() {
        "rgb8" => (3, &[0, 1, 2]),
        "bgr8" => (3, &[2, 1, 0]),
        "rgba8" => (4, &[0, 1, 2]),
        "bgra8" => (4, &[2, 1, 0]),
        "mono8" => (1, &[0]),
        other => {
            return Err(DecodeError::new(
                "encoding",
                format!("unsupported pixel encoding `{other}` (rgb8, bgr8, rgba8, bgra8, mono8)"),
            ));
        }
    };
    let (h, w) = (msg.height as usize, msg.width as usize);
    if h == 0 || w == 0 || h > MAX_SIDE || w > MAX_SIDE {
        return Err(DecodeError::new(
            "height",
            format!("image is {h}x{w}, expected 1..={MAX_SIDE} on each side"),
        ));
    }
    let step = msg.step as usize;
    if step < w * bpp {
        return Err(DecodeError::new(
            "step",
            format!(
                "row length {step} bytes is shorter than {w} {} pixels ({} bytes)",
                msg.encoding,
                w * bpp
            ),
        ));
    }
    if msg.data.len() != h * step {
        return Err(DecodeError::new(
            "data",
            format!(
                "{} bytes, expected height x step = {h} x {step} = {}",
                msg.data.len(),
                h * step
            ),
        ));
    }
    let mut out = Vec::with_capacity(h * w * order.len());
    for row in msg.data.chunks_exact(step) {
        for px in row[..w * bpp].chunks_exact(bpp) {
            out.extend(order.iter().map(|&i| px[i]));
        }
    }
    Image::new(h, w, order.len(), out).map_err(|e| DecodeError::new("data", e.to_string()))
}

/// What a `CompressedImage.format` names.
enum Format {
    Jpeg,
    Png,
}

fn format_of(format: &str) -> Decoded<Format> {
    let f = format.to_ascii_lowercase();
    if f.contains("compresseddepth") {
        return Err(DecodeError::new(
            "format",
            format!("`{format}` is a depth image, not a camera frame"),
        ));
    }
    // image_transport writes e.g. `rgb8; jpeg compressed bgr8`; plain writers `jpeg` / `png`.
    if f.contains("jpeg") || f.contains("jpg") {
        Ok(Format::Jpeg)
    } else if f.contains("png") {
        Ok(Format::Png)
    } else {
        Err(DecodeError::new(
            "format",
            format!("unsupported compression format `{format}` (jpeg, png)"),
        ))
    }
}

/// A compressed image decoded to pixels.
pub(crate) fn decode_compressed(msg: &CompressedImage) -> Decoded<Image> {
    let image = match format_of(&msg.format)? {
        Format::Jpeg => decode_jpeg(&msg.data),
        Format::Png => decode_png(&msg.data),
    }?;
    if image.height() > MAX_SIDE || image.width() > MAX_SIDE {
        return Err(DecodeError::new(
            "data",
            format!(
                "image is {}x{}, expected at most {MAX_SIDE} on each side",
                image.height(),
                image.width()
            ),
        ));
    }
    Ok(image)
}

fn decode_jpeg(data: &[u8]) -> Decoded<Image> {
    use zune_core::bytestream::ZCursor;
    use zune_core::colorspace::ColorSpace;
    use zune_core::options::DecoderOptions;
    let bad = |m: String| DecodeError::new("data", format!("not a decodable JPEG: {m}"));
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::RGB)
        .set_max_width(MAX_SIDE)
        .set_max_height(MAX_SIDE);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(data), options);
    let pixels = decoder.decode().map_err(|e| bad(e.to_string()))?;
    let info = decoder
        .info()
        .ok_or_else(|| bad("no image header".into()))?;
    let (h, w) = (usize::from(info.height), usize::from(info.width));
    Image::new(h, w, 3, pixels).map_err(|e| bad(e.to_string()))
}

fn decode_png(data: &[u8]) -> Decoded<Image> {
    let bad = |m: String| DecodeError::new("data", format!("not a decodable PNG: {m}"));
    let mut decoder = png::Decoder::new(Cursor::new(data));
    // Palette and low bit depths expanded, 16-bit stripped: 8-bit grey, grey+alpha, RGB, RGBA.
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder.read_info().map_err(|e| bad(e.to_string()))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| bad("image too large".into()))?;
    let mut buf = vec![0; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| bad(e.to_string()))?;
    buf.truncate(info.buffer_size());
    let (h, w) = (info.height as usize, info.width as usize);
    let (bpp, keep) = match info.color_type {
        png::ColorType::Grayscale => (1, 1),
        png::ColorType::GrayscaleAlpha => (2, 1),
        png::ColorType::Rgb => (3, 3),
        png::ColorType::Rgba => (4, 3),
        png::ColorType::Indexed => return Err(bad("palette left unexpanded".into())),
    };
    let pixels: Vec<u8> = if bpp == keep {
        buf
    } else {
        buf.chunks_exact(bpp)
            .flat_map(|px| px[..keep].iter().copied())
            .collect()
    };
    Image::new(h, w, keep, pixels).map_err(|e| bad(e.to_string()))
}

/// Resizes to `height` x `width` with PIL's box filter (`Image.BOX`): separable, each output
/// pixel the mean of the input pixels whose centres fall in its footprint (nearest neighbour
/// when enlarging), rounded to `u8` after each pass as PIL does.
pub(crate) fn resize_box(image: &Image, height: usize, width: usize) -> Image {
    let [h, w, c] = image.shape();
    if (h, w) == (height, width) {
        return image.clone();
    }
    // Horizontal pass: h x width.
    let cols = box_weights(w, width);
    let mut mid = vec![0u8; h * width * c];
    for y in 0..h {
        for (x, (start, n)) in cols.iter().enumerate() {
            for ch in 0..c {
                let sum: u32 = (*start..start + n)
                    .map(|sx| u32::from(image.data()[(y * w + sx) * c + ch]))
                    .sum();
                mid[(y * width + x) * c + ch] = rounded_mean(sum, *n);
            }
        }
    }
    // Vertical pass: height x width.
    let rows = box_weights(h, height);
    let mut out = vec![0u8; height * width * c];
    for (y, (start, n)) in rows.iter().enumerate() {
        for x in 0..width {
            for ch in 0..c {
                let sum: u32 = (*start..start + n)
                    .map(|sy| u32::from(mid[(sy * width + x) * c + ch]))
                    .sum();
                out[(y * width + x) * c + ch] = rounded_mean(sum, *n);
            }
        }
    }
    // The buffer has exactly height * width * c bytes.
    Image::new(height, width, c, out).unwrap_or_else(|_| image.clone())
}

/// For each of `out` output pixels along an axis of `input` pixels: the first input pixel and
/// how many have their centres in the output pixel's footprint (PIL's `precompute_coeffs`
/// with the box filter: support `0.5 * max(scale, 1)` around the output centre).
fn box_weights(input: usize, out: usize) -> Vec<(usize, usize)> {
    let scale = input as f64 / out as f64;
    let support = 0.5 * scale.max(1.0);
    (0..out)
        .map(|i| {
            let centre = (i as f64 + 0.5) * scale;
            let lo = ((centre - support + 0.5).floor().max(0.0)) as usize;
            let hi = ((centre + support + 0.5).floor() as usize).min(input);
            // Input pixel j (centre j + 0.5) counts when -0.5 < (j + 0.5 - centre) / s <= 0.5.
            let s = scale.max(1.0);
            let first = (lo..hi)
                .find(|&j| (j as f64 + 0.5 - centre) / s > -0.5)
                .unwrap_or(lo);
            let last = (first..hi)
                .take_while(|&j| (j as f64 + 0.5 - centre) / s <= 0.5)
                .last()
                .unwrap_or(first);
            (first, last + 1 - first)
        })
        .collect()
}

fn rounded_mean(sum: u32, n: usize) -> u8 {
    let n = n.max(1) as u32;
    // Half up, as PIL's fixed-point rounding; the mean of u8 values fits in u8.
    u8::try_from((2 * sum + n) / (2 * n)).unwrap_or(u8::MAX)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn raw(encoding: &str, h: u32, w: u32, step: u32, data: Vec<u8>) -> stellar_ros2::Image {
        stellar_ros2::Image {
            height: h,
            width: w,
            encoding: encoding.into(),
            step,
            data,
            ..Default::default()
        }
    }

    #[test]
    fn bgr_and_padded_rows_become_rgb() {
        // 2x2 bgr8 with 2 bytes of row padding (step 8).
        let data = vec![1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12, 0, 0];
        let img = decode_raw(&raw("bgr8", 2, 2, 8, data)).unwrap();
        assert_eq!(img.shape(), [2, 2, 3]);
        assert_eq!(img.data(), &[3, 2, 1, 6, 5, 4, 9, 8, 7, 12, 11, 10]);
        let img = decode_raw(&raw("bgra8", 1, 1, 4, vec![1, 2, 3, 4])).unwrap();
        assert_eq!(img.data(), &[3, 2, 1]);
        let img = decode_raw(&raw("mono8", 1, 2, 2, vec![5, 6])).unwrap();
        assert_eq!(img.shape(), [1, 2, 1]);
    }

    #[test]
    fn bad_raw_images_name_the_field() {
        let e = decode_raw(&raw("rgb8", 2, 2, 6, vec![0; 11])).unwrap_err();
        assert_eq!(e.field, "data");
        let e = decode_raw(&raw("rgb8", 2, 2, 5, vec![0; 10])).unwrap_err();
        assert_eq!(e.field, "step");
        let e = decode_raw(&raw("16UC1", 1, 1, 2, vec![0; 2])).unwrap_err();
        assert_eq!(e.field, "encoding");
        let e = decode_raw(&raw("rgb8", 0, 2, 6, vec![])).unwrap_err();
        assert_eq!(e.field, "height");
    }

    #[test]
    fn compressed_formats_are_checked() {
        let msg = |format: &str, data: Vec<u8>| CompressedImage {
            format: format.into(),
            data,
            ..Default::default()
        };
        assert_eq!(
            decode_compressed(&msg("tiff", vec![])).unwrap_err().field,
            "format"
        );
        assert_eq!(
            decode_compressed(&msg("16UC1; compressedDepth png", vec![]))
                .unwrap_err()
                .field,
            "format"
        );
        for f in ["jpeg", "rgb8; jpeg compressed bgr8", "png"] {
            let e = decode_compressed(&msg(f, b"garbage".to_vec())).unwrap_err();
            assert_eq!(e.field, "data", "{f}");
        }
    }

    #[test]
    fn box_resize_averages_blocks_and_repeats_when_enlarging() {
        // 2x4 grey -> 1x2: means of the 2x2 blocks.
        let img = Image::new(2, 4, 1, vec![0, 2, 10, 20, 4, 6, 30, 41]).unwrap();
        let small = resize_box(&img, 1, 2);
        // Horizontal pass rounds first: [1, 15; 5, 36] -> vertical: [3, 26 (25.5 half up)].
        assert_eq!(small.data(), &[3, 26]);
        let big = resize_box(&Image::new(1, 2, 1, vec![7, 9]).unwrap(), 2, 4);
        assert_eq!(big.data(), &[7, 7, 9, 9, 7, 7, 9, 9]);
        // A non-integer factor: 5 -> 2 takes the pixels with centres in (0, 2.5] and (2.5, 5].
        assert_eq!(box_weights(5, 2), vec![(0, 3), (3, 2)]);
    }
}
