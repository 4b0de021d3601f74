//! PNG encoding and decoding of camera images (LeRobot stores `image` features as PNG bytes).

use std::io::Cursor;

use stellar_data::Image;

/// Encodes an 8-bit RGB (3 channels) or grey (1 channel) image as PNG with fast compression.
pub fn encode_png(img: &Image) -> Result<Vec<u8>, String> {
    let color = match img.channels() {
        1 => png::ColorType::Grayscale,
        3 => png::ColorType::Rgb,
        4 => png::ColorType::Rgba,
        c => return Err(format!("cannot encode a {c}-channel image as PNG")),
    };
    let mut out = Vec::with_capacity(img.data().len() / 2 + 64);
    let mut enc = png::Encoder::new(&mut out, img.width() as u32, img.height() as u32);
    enc.set_color(color);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Fast);
    let mut w = enc.write_header().map_err(|e| e.to_string())?;
    w.write_image_data(img.data()).map_err(|e| e.to_string())?;
    w.finish().map_err(|e| e.to_string())?;
    Ok(out)
}

/// Decodes PNG bytes to an 8-bit image with `want_channels` channels (drops alpha or
/// replicates grey where the file differs from the declared channel count).
pub fn decode_png(bytes: &[u8], want_channels: usize) -> Result<Image, String> {
    if !bytes.starts_with(b"\x89PNG") {
        return Err(
            "image bytes are not PNG (only PNG images stored in parquet are decoded)".into(),
        );
    }
    let mut dec = png::Decoder::new(Cursor::new(bytes));
    dec.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = dec.read_info().map_err(|e| e.to_string())?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| "PNG too large".to_string())?;
    let mut buf = vec![0u8; size];
    let info = reader.next_frame(&mut buf).map_err(|e| e.to_string())?;
    buf.truncate(info.buffer_size());
    let (h, w) = (info.height as usize, info.width as usize);
    let have = info.color_type.samples();
    let data = match (have, want_channels) {
        (a, b) if a == b => buf,
        (4, 3) => buf
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        (1, 3) => buf.iter().flat_map(|&g| [g, g, g]).collect(),
        (2, 3) => buf
            .chunks_exact(2)
            .flat_map(|p| [p[0], p[0], p[0]])
            .collect(),
        (a, b) => return Err(format!("PNG has {a} channels, the feature declares {b}")),
    };
    Image::new(h, w, want_channels, data).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip_is_lossless() -> Result<(), String> {
        let data: Vec<u8> = (0..5 * 7 * 3).map(|i| (i * 37 % 251) as u8).collect();
        let img = Image::new(5, 7, 3, data).map_err(|e| e.to_string())?;
        let bytes = encode_png(&img)?;
        let back = decode_png(&bytes, 3)?;
        assert_eq!(back, img);
        Ok(())
    }

    #[test]
    fn non_png_bytes_are_rejected() {
        assert!(decode_png(b"\xff\xd8\xff\xe0jpeg", 3).is_err());
    }
}
