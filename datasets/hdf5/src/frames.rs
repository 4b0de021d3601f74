//! Camera images read whole and cut into frames on every core.
//!
//! A `(T, height, width, 3)` uint8 dataset is read without libhdf5's per-element machinery
//! where its storage allows: a contiguous, unfiltered dataset (LIBERO's raw images) by reading
//! its bytes from the file at the offset libhdf5 reports, a few frames per read; a chunked one
//! compressed with deflate (robomimic's `--compress`, h5py's `compression="gzip"`, with or
//! without the shuffle filter) by reading each whole chunk where libhdf5's chunk index puts it
//! and inflating it here. Threads (one per core) take contiguous runs of frames (or of chunk
//! rows along the time axis), so every frame's buffer is written by one thread only, and each
//! frame is turned by 180 degrees while it is cut out when the layout asks for it. Any other
//! storage (compact, external, other filters, a user block, chunks never written) goes through
//! libhdf5's own read, cut into frames the same way. The bytes are the same either way.

use std::fs::File;
use std::ops::Range;
#[cfg(unix)]
use std::os::unix::fs::FileExt;

use hdf5::filters::Filter;

use crate::error::{Error, Result};
use crate::h5::H5;

/// Bytes read from the file at a time by one thread on the contiguous path.
const READ_BYTES: usize = 256 << 10;
/// Fewest frames worth a thread of their own.
const MIN_FRAMES_PER_THREAD: usize = 8;

/// Threads to cut frames on: one per core.
fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Runs `f` over `n` items split into contiguous ranges, one per core (at least `min` items
/// each), the first range on the calling thread; the results in order.
fn par_ranges<T: Send>(
    n: usize,
    min: usize,
    f: impl Fn(Range<usize>) -> Result<Vec<T>> + Sync,
) -> Result<Vec<T>> {
    let threads = cores().min(n / min.max(1)).max(1);
    if threads == 1 {
        return f(0..n);
    }
    let bounds: Vec<usize> = (0..=threads).map(|i| i * n / threads).collect();
    let f = &f;
    let parts: Vec<Result<Vec<T>>> = std::thread::scope(|s| {
        let handles: Vec<_> = bounds[1..]
            .windows(2)
            .map(|w| {
                let r = w[0]..w[1];
                s.spawn(move || f(r))
            })
            .collect();
        let mut parts = vec![f(bounds[0]..bounds[1])];
        for h in handles {
            parts.push(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)));
        }
        parts
    });
    let mut out = Vec::with_capacity(n);
    for p in parts {
        out.extend(p?);
    }
    Ok(out)
}

/// The output position of input byte `k` of a 16-pixel RGB block turned by 180 degrees.
const BLOCK: usize = 48;
const TURN: [usize; BLOCK] = {
    let mut p = [0; BLOCK];
    let mut k = 0;
    while k < BLOCK {
        p[k] = (15 - k / 3) * 3 + k % 3;
        k += 1;
    }
    p
};

/// An HWC image turned by 180 degrees (`img[::-1, ::-1]`: the pixel order reversed), appended
/// to `out`. RGB images go 16 pixels at a time through a fixed byte permutation.
pub(crate) fn rotate_180_into(data: &[u8], channels: usize, out: &mut Vec<u8>) {
    out.reserve(data.len());
    if channels != 3 {
        for px in data.chunks_exact(channels.max(1)).rev() {
            out.extend_from_slice(px);
        }
        return;
    }
    let blocks = data.rchunks_exact(BLOCK);
    let head = blocks.remainder();
    for b in blocks {
        let mut turned = [0u8; BLOCK];
        for (t, &i) in turned.iter_mut().zip(TURN.iter()) {
            *t = b[i];
        }
        out.extend_from_slice(&turned);
    }
    for px in head.chunks_exact(3).rev() {
        out.extend_from_slice(px);
    }
}

/// A frame's own copy of `data`, turned when `rotate`.
fn cut(data: &[u8], rotate: bool) -> Vec<u8> {
    if rotate {
        let mut out = Vec::with_capacity(data.len());
        rotate_180_into(data, 3, &mut out);
        out
    } else {
        data.to_vec()
    }
}

/// Where a dataset's bytes lie, when they can be read without libhdf5.
enum Storage {
    /// One run of bytes at this file offset.
    Contiguous(u64),
    /// Whole chunks compressed with deflate: the chunk shape and each chunk's (first element
    /// position, file offset, stored size).
    Deflate {
        chunk: [usize; 4],
        chunks: Vec<([usize; 4], u64, usize)>,
    },
}

/// How `ds` (uint8, `shape`) is stored, when this module reads it itself.
fn storage(h5: &H5, ds: &hdf5::Dataset, shape: [usize; 4]) -> Option<Storage> {
    if !cfg!(unix) || h5.file().userblock() != 0 {
        return None;
    }
    let dcpl = ds.dcpl().ok()?;
    if !dcpl.external().is_empty() {
        return None;
    }
    let bytes = shape.iter().product::<usize>() as u64;
    if !ds.is_chunked() {
        let filters = ds.filters();
        if !filters.is_empty() || ds.storage_size() != bytes {
            return None;
        }
        return ds.offset().map(Storage::Contiguous);
    }
    let filters = ds.filters();
    let deflate = filters.iter().any(|f| matches!(f, Filter::Deflate(_)));
    // The shuffle filter leaves one-byte elements as they are.
    if !deflate
        || filters
            .iter()
            .any(|f| !matches!(f, Filter::Deflate(_) | Filter::Shuffle))
    {
        return None;
    }
    let chunk: [usize; 4] = ds.chunk()?.try_into().ok()?;
    if chunk.contains(&0) {
        return None;
    }
    let expected: usize = (0..4).map(|d| shape[d].div_ceil(chunk[d])).product();
    let n = ds.num_chunks()?;
    if n != expected {
        // Chunks never written hold the fill value: libhdf5 knows it.
        return None;
    }
    let mut chunks = Vec::with_capacity(n);
    for i in 0..n {
        let info = ds.chunk_info(i)?;
        if info.filter_mask != 0 || info.offset.len() != 4 {
            return None;
        }
        let at: [usize; 4] = std::array::from_fn(|d| info.offset[d] as usize);
        if (0..4).any(|d| !at[d].is_multiple_of(chunk[d]) || at[d] >= shape[d]) {
            return None;
        }
        chunks.push((at, info.addr, usize::try_from(info.size).ok()?));
    }
    chunks.sort_by_key(|c| c.0);
    Some(Storage::Deflate { chunk, chunks })
}

impl H5 {
    /// The `uint8` image dataset at `object`, shape `(rows, height, width, 3)`: its
    /// `[height, width, 3]` and one buffer per frame, turned by 180 degrees when `rotate`.
    pub fn read_image_frames(
        &self,
        object: &str,
        rows: usize,
        rotate: bool,
    ) -> Result<([usize; 3], Vec<Vec<u8>>)> {
        let ds = self.dataset(object)?;
        let dims = self.image_shape(object, &ds.shape(), Some(rows))?;
        self.check_u8_images(object, &ds)?;
        let frame = dims.iter().product::<usize>();
        let shape = [rows, dims[0], dims[1], dims[2]];
        let frames = match storage(self, &ds, shape) {
            Some(Storage::Contiguous(offset)) => {
                self.contiguous(object, offset, rows, frame, rotate)?
            }
            Some(Storage::Deflate { chunk, chunks }) => {
                self.deflated(object, shape, chunk, &chunks, rotate)?
            }
            None => {
                let data = ds.read_raw::<u8>().map_err(|e| {
                    self.value_error(object, format!("cannot read the images: {e}"))
                })?;
                if data.len() != rows * frame {
                    return Err(self.value_error(
                        object,
                        format!("read {} bytes, expected {}", data.len(), rows * frame),
                    ));
                }
                par_ranges(rows, MIN_FRAMES_PER_THREAD, |r| {
                    Ok(r.map(|i| cut(&data[i * frame..(i + 1) * frame], rotate))
                        .collect())
                })?
            }
        };
        Ok((dims, frames))
    }

    fn open_raw(&self) -> Result<File> {
        File::open(self.path()).map_err(|source| Error::Io {
            path: self.path().to_path_buf(),
            source,
        })
    }

    /// A read of `buf.len()` bytes at `offset` of `file`, or an error naming `object`.
    fn read_at(&self, file: &File, object: &str, buf: &mut [u8], offset: u64) -> Result<()> {
        #[cfg(unix)]
        let read = file.read_exact_at(buf, offset);
        #[cfg(not(unix))]
        let read: std::io::Result<()> = {
            let _ = (file, offset);
            Err(std::io::Error::other("positioned reads need a unix system"))
        };
        read.map_err(|e| {
            self.value_error(
                object,
                format!("cannot read {} bytes at offset {offset}: {e}", buf.len()),
            )
        })
    }

    /// Frames of a contiguous dataset at `offset`, read a few at a time on every core.
    fn contiguous(
        &self,
        object: &str,
        offset: u64,
        rows: usize,
        frame: usize,
        rotate: bool,
    ) -> Result<Vec<Vec<u8>>> {
        let file = self.open_raw()?;
        let len = file.metadata().map(|m| m.len()).unwrap_or(0);
        let end = offset + (rows * frame) as u64;
        if end > len {
            return Err(self.value_error(
                object,
                format!(
                    "the images end at byte {end}, past the file's end ({len} bytes): truncated?"
                ),
            ));
        }
        let per_read = (READ_BYTES / frame.max(1)).max(1);
        par_ranges(rows, MIN_FRAMES_PER_THREAD, |r| {
            let mut out = Vec::with_capacity(r.len());
            let mut buf = vec![0u8; per_read.min(r.len()) * frame];
            let mut i = r.start;
            while i < r.end {
                let k = per_read.min(r.end - i);
                let buf = &mut buf[..k * frame];
                self.read_at(&file, object, buf, offset + (i * frame) as u64)?;
                out.extend(buf.chunks_exact(frame).map(|f| cut(f, rotate)));
                i += k;
            }
            Ok(out)
        })
    }

    /// Frames of a deflate-compressed chunked dataset: each thread takes a run of chunk rows
    /// along the time axis, reads and inflates their chunks and copies them into its frames.
    fn deflated(
        &self,
        object: &str,
        shape: [usize; 4],
        chunk: [usize; 4],
        chunks: &[([usize; 4], u64, usize)],
        rotate: bool,
    ) -> Result<Vec<Vec<u8>>> {
        let file = self.open_raw()?;
        let [rows, h, w, c] = shape;
        let frame = h * w * c;
        let slabs = rows.div_ceil(chunk[0]);
        let chunk_bytes: usize = chunk.iter().product();
        // `chunks` is sorted by position: slab s's chunks are one run.
        let first_of = |s: usize| chunks.partition_point(|(at, ..)| at[0] < s * chunk[0]);
        par_ranges(slabs, 1, |slab_range| {
            let t0 = slab_range.start * chunk[0];
            let t1 = (slab_range.end * chunk[0]).min(rows);
            let mut frames: Vec<Vec<u8>> = (t0..t1).map(|_| vec![0u8; frame]).collect();
            let mut packed = Vec::new();
            let mut plain = vec![0u8; chunk_bytes];
            for &(at, addr, size) in &chunks[first_of(slab_range.start)..first_of(slab_range.end)] {
                packed.resize(size, 0);
                self.read_at(&file, object, &mut packed, addr)?;
                let (got, rc) = zlib_rs::decompress_slice(
                    &mut plain,
                    &packed,
                    zlib_rs::InflateConfig::default(),
                );
                if rc != zlib_rs::ReturnCode::Ok || got.len() != chunk_bytes {
                    return Err(self.value_error(
                        object,
                        format!(
                            "the chunk at {at:?} (file offset {addr}, {size} bytes) does not inflate to {chunk_bytes} bytes ({rc:?}): corrupt?"
                        ),
                    ));
                }
                scatter(&plain, at, chunk, shape, &mut frames[at[0] - t0..]);
            }
            if rotate {
                for f in &mut frames {
                    let mut turned = Vec::with_capacity(frame);
                    rotate_180_into(f, c, &mut turned);
                    *f = turned;
                }
            }
            Ok(frames)
        })
    }
}

/// Copies the chunk `plain` (shape `chunk`, first element at `at`) into `frames` (from frame
/// `at[0]` on) of a dataset of `shape`, leaving out what lies past the dataset's edges.
fn scatter(
    plain: &[u8],
    at: [usize; 4],
    chunk: [usize; 4],
    shape: [usize; 4],
    frames: &mut [Vec<u8>],
) {
    let [_, _, w, c] = shape;
    let span = |d: usize| chunk[d].min(shape[d] - at[d]);
    let (nt, ny, nx, nc) = (span(0), span(1), span(2), span(3));
    let (sy, sx) = (chunk[2] * chunk[3], chunk[3]);
    let st = chunk[1] * sy;
    for (t, f) in frames.iter_mut().take(nt).enumerate() {
        for y in 0..ny {
            let src = t * st + y * sy;
            let dst = ((at[1] + y) * w + at[2]) * c + at[3];
            if nc == c && chunk[3] == c {
                // Whole pixels along the row: one run.
                f[dst..dst + nx * c].copy_from_slice(&plain[src..src + nx * c]);
            } else {
                for x in 0..nx {
                    let (s, d) = (src + x * sx, dst + x * c);
                    f[d..d + nc].copy_from_slice(&plain[s..s + nc]);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn slow_rotate(data: &[u8], channels: usize) -> Vec<u8> {
        data.chunks_exact(channels)
            .rev()
            .flat_map(|p| p.iter().copied())
            .collect()
    }

    #[test]
    fn rotation_reverses_the_pixels() {
        for (pixels, channels) in [
            (0, 3),
            (1, 3),
            (15, 3),
            (16, 3),
            (17, 3),
            (100, 3),
            (5, 1),
            (7, 4),
        ] {
            let data: Vec<u8> = (0..pixels * channels)
                .map(|i| (i * 37 % 251) as u8)
                .collect();
            let mut out = Vec::new();
            rotate_180_into(&data, channels, &mut out);
            assert_eq!(
                out,
                slow_rotate(&data, channels),
                "{pixels} pixels of {channels}"
            );
        }
    }

    #[test]
    fn ranges_cover_every_item_in_order() -> Result<()> {
        for n in [0, 1, 7, 8, 17, 100] {
            let got = par_ranges(n, 2, |r| Ok(r.collect()))?;
            assert_eq!(got, (0..n).collect::<Vec<_>>());
        }
        Ok(())
    }
}
