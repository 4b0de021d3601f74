//! Camera images as dense `u8` height x width x channels buffers.

use crate::error::{Error, Result};

/// One camera image, row-major `u8` in HWC order (the layout LeRobot and MuJoCo use).
/// Serialised as its shape and bytes; deserialising checks them like [`Image::new`].
#[derive(Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "RawImage")]
pub struct Image {
    height: usize,
    width: usize,
    channels: usize,
    data: Vec<u8>,
}

/// An image as it arrives from the wire, before its shape is checked.
#[derive(serde::Deserialize)]
struct RawImage {
    height: usize,
    width: usize,
    channels: usize,
    data: Vec<u8>,
}

impl TryFrom<RawImage> for Image {
    type Error = Error;

    fn try_from(raw: RawImage) -> Result<Self> {
        Image::new(raw.height, raw.width, raw.channels, raw.data)
    }
}

impl Image {
    /// Wraps `data` as an image, checking that its length is `height * width * channels`.
    pub fn new(height: usize, width: usize, channels: usize, data: Vec<u8>) -> Result<Self> {
        let expected = height * width * channels;
        if data.len() != expected {
            return Err(Error::Shape {
                what: format!("image {height}x{width}x{channels}"),
                expected,
                actual: data.len(),
            });
        }
        Ok(Self {
            height,
            width,
            channels,
            data,
        })
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Channels per pixel (3 for RGB).
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// Shape as `[height, width, channels]`.
    pub fn shape(&self) -> [usize; 3] {
        [self.height, self.width, self.channels]
    }

    /// The raw HWC bytes.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// Consumes the image, returning its HWC bytes.
    pub fn into_data(self) -> Vec<u8> {
        self.data
    }

    /// The pixel value at row `y`, column `x`, channel `c`, if inside the image.
    pub fn get(&self, y: usize, x: usize, c: usize) -> Option<u8> {
        if y < self.height && x < self.width && c < self.channels {
            self.data
                .get((y * self.width + x) * self.channels + c)
                .copied()
        } else {
            None
        }
    }
}

impl std::fmt::Debug for Image {
    // Pixel dumps are useless in logs; print the shape only.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Image({}x{}x{})", self.height, self.width, self.channels)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indexing_is_row_major_hwc() -> Result<()> {
        let data: Vec<u8> = (0..24).collect();
        let img = Image::new(2, 4, 3, data)?;
        assert_eq!(img.get(0, 0, 0), Some(0));
        assert_eq!(img.get(0, 1, 2), Some(5));
        assert_eq!(img.get(1, 3, 2), Some(23));
        assert_eq!(img.get(2, 0, 0), None);
        Ok(())
    }

    #[test]
    fn wrong_length_is_an_error() {
        let err = Image::new(2, 2, 3, vec![0; 11]).err();
        assert!(matches!(
            err,
            Some(Error::Shape {
                expected: 12,
                actual: 11,
                ..
            })
        ));
    }
}
