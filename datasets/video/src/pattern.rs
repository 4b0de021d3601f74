//! The moving test pattern the video tests, the checked-in LeRobot video sample
//! (`datasets/lerobot/python/write_video_sample.py`, which computes the same in numpy) and the
//! benchmark encode: frames that differ a lot from one to the next, so a decoder that hands out
//! a neighbouring frame is caught, yet smooth enough that lossy video keeps them above 30 dB.

use stellar_data::Image;

/// Triangle wave of period 512 over 0..=255.
fn tri(v: usize) -> u8 {
    let v = v % 512;
    (if v < 256 { v } else { 511 - v }) as u8
}

/// Frame `t` of sequence `seq` (an episode), `size x size` RGB: three triangle-wave gradients
/// (red along x, green along y, blue along the diagonal) moving by 12, 7 and 20 levels a
/// frame. (Sharp-edged shapes on top were tried: chroma subsampling at CRF 30 takes them
/// below 30 dB in every codec, so they would test the encoder, not the decoder.)
pub fn pattern(seq: usize, t: usize, size: usize) -> Image {
    let mut data = Vec::with_capacity(size * size * 3);
    for y in 0..size {
        for x in 0..size {
            data.extend([
                tri(4 * x + 12 * t + 50 * seq),
                tri(4 * y + 7 * t + 30 * seq),
                tri(3 * (x + y) + 20 * t + 90 * seq),
            ]);
        }
    }
    // The length is size * size * 3 by construction.
    Image::new(size, size, 3, data).unwrap_or_else(|_| unreachable!())
}
