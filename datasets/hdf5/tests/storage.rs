//! Camera images read the same whatever their storage: contiguous, chunked with deflate (with
//! and without shuffle, chunks that cut pixels apart), chunked without filters and with a
//! checksum (read by libhdf5), equal to libhdf5's own read of the bytes, turned upright where
//! the layout asks; a corrupt chunk is an error naming the dataset.
#![allow(clippy::unwrap_used)]

mod common;

use std::path::Path;
use std::sync::Mutex;

use stellar_data::Episode;
use stellar_hdf5::{Hdf5Config, Hdf5Source, RobomimicLayout};

use common::fixtures;

/// Held by each test: a file open for writing is locked by libhdf5, and a child process
/// (the fixture writer) started meanwhile would inherit the lock.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// How a test file stores its camera.
#[derive(Clone, Copy, Debug)]
enum Storage {
    Contiguous,
    Deflate([usize; 4]),
    ShuffleDeflate([usize; 4]),
    Chunked([usize; 4]),
    ChecksumDeflate([usize; 4]),
}

const T: usize = 13;
const H: usize = 9;
const W: usize = 11;

fn pixels(demo: usize) -> Vec<u8> {
    (0..T * H * W * 3)
        .map(|i| ((i * 31 + demo * 7 + i / 97) % 251) as u8)
        .collect()
}

/// A robomimic-layout file of two demonstrations whose camera is stored as `storage`.
fn write(path: &Path, storage: Storage) {
    let f = hdf5::File::create(path).unwrap();
    let data = f.create_group("data").unwrap();
    for demo in 0..2 {
        let g = data.create_group(&format!("demo_{demo}")).unwrap();
        let values: Vec<f64> = (0..T * 3).map(|i| i as f64 * 0.5).collect();
        let rows = |name: &str, width: usize| {
            g.new_dataset::<f64>()
                .shape((T, width))
                .create(name)
                .unwrap()
                .write_raw(&values[..T * width])
                .unwrap();
        };
        rows("actions", 3);
        rows("states", 2);
        for name in ["rewards", "dones"] {
            g.new_dataset::<f64>()
                .shape(T)
                .create(name)
                .unwrap()
                .write_raw(&vec![0.0; T])
                .unwrap();
        }
        let obs = g.create_group("obs").unwrap();
        obs.new_dataset::<f64>()
            .shape((T, 3))
            .create("robot0_eef_pos")
            .unwrap()
            .write_raw(&values)
            .unwrap();
        let b = obs.new_dataset::<u8>().shape((T, H, W, 3));
        let b = match storage {
            Storage::Contiguous => b,
            Storage::Deflate(c) => b.chunk((c[0], c[1], c[2], c[3])).deflate(4),
            Storage::ShuffleDeflate(c) => b.chunk((c[0], c[1], c[2], c[3])).shuffle().deflate(6),
            Storage::Chunked(c) => b.chunk((c[0], c[1], c[2], c[3])),
            Storage::ChecksumDeflate(c) => {
                b.chunk((c[0], c[1], c[2], c[3])).deflate(1).fletcher32()
            }
        };
        b.create("agentview_image")
            .unwrap()
            .write_raw(&pixels(demo))
            .unwrap();
    }
}

fn layout(rotate: bool) -> Hdf5Config {
    Hdf5Config {
        robomimic: RobomimicLayout {
            state_keys: vec!["robot0_eef_pos".into()],
            rotate_180: rotate,
            instruction: Some("lift the cube".into()),
            ..RobomimicLayout::robomimic()
        },
        ..Hdf5Config::default()
    }
}

fn read(path: &Path, cfg: &Hdf5Config) -> Vec<Episode> {
    Hdf5Source::open(path, cfg)
        .unwrap()
        .map(|e| e.unwrap())
        .collect()
}

fn turned(frame: &[u8]) -> Vec<u8> {
    frame.chunks_exact(3).rev().flatten().copied().collect()
}

#[test]
fn every_storage_reads_the_same_frames() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    for (k, storage) in [
        Storage::Contiguous,
        Storage::Deflate([4, 3, 5, 2]),
        Storage::Deflate([13, 9, 11, 3]),
        Storage::Deflate([1, 9, 11, 3]),
        Storage::Deflate([5, 4, 4, 1]),
        Storage::ShuffleDeflate([3, 9, 2, 3]),
        Storage::Chunked([4, 3, 5, 2]),
        Storage::ChecksumDeflate([4, 3, 5, 2]),
    ]
    .into_iter()
    .enumerate()
    {
        let path = dir.path().join(format!("storage_{k}.hdf5"));
        write(&path, storage);
        for rotate in [false, true] {
            let episodes = read(&path, &layout(rotate));
            assert_eq!(episodes.len(), 2);
            for (demo, ep) in episodes.iter().enumerate() {
                let want = pixels(demo);
                assert_eq!(ep.frames.len(), T);
                for (i, f) in ep.frames.iter().enumerate() {
                    let img = &f.images["agentview"];
                    assert_eq!(img.shape(), [H, W, 3]);
                    let raw = &want[i * H * W * 3..(i + 1) * H * W * 3];
                    let expected = if rotate { turned(raw) } else { raw.to_vec() };
                    assert_eq!(
                        img.data(),
                        expected.as_slice(),
                        "{storage:?}, rotate {rotate}, demo {demo}, frame {i}"
                    );
                }
            }
        }
    }
}

/// The fixtures' cameras (LIBERO's contiguous, robomimic's gzip-compressed as h5py chunks
/// them) equal libhdf5's read of every frame.
#[test]
fn fixture_cameras_equal_libhdf5_reads() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    for (folder, key, camera, rotate) in [
        ("libero", "agentview_rgb", "image", true),
        ("libero", "eye_in_hand_rgb", "wrist_image", true),
        ("robomimic", "agentview_image", "agentview", false),
        (
            "multitask",
            "robot0_eye_in_hand_image",
            "robot0_eye_in_hand",
            false,
        ),
    ] {
        let dir = fixtures().join(folder);
        let source = Hdf5Source::open(&dir, &Hdf5Config::default()).unwrap();
        let files: Vec<_> = source.files();
        let episodes: Vec<Episode> = source.map(|e| e.unwrap()).collect();
        let mut next = episodes.iter();
        for file in files {
            let h5 = hdf5::File::open(&file).unwrap();
            let mut demos = h5.group("data").unwrap().member_names().unwrap();
            demos.sort_by_key(|d| d.trim_start_matches("demo_").parse::<u64>().unwrap());
            for demo in demos {
                let ds = h5.dataset(&format!("data/{demo}/obs/{key}")).unwrap();
                let raw = ds.read_raw::<u8>().unwrap();
                let ep = next.next().unwrap();
                let n = raw.len() / ep.frames.len();
                for (i, f) in ep.frames.iter().enumerate() {
                    let frame = &raw[i * n..(i + 1) * n];
                    let expected = if rotate {
                        turned(frame)
                    } else {
                        frame.to_vec()
                    };
                    assert_eq!(
                        f.images[camera].data(),
                        expected.as_slice(),
                        "{} {demo} {key} frame {i}",
                        file.display()
                    );
                }
            }
        }
    }
}

#[test]
fn a_corrupt_chunk_is_an_error_naming_the_dataset() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("corrupt.hdf5");
    write(&path, Storage::Deflate([4, 9, 11, 3]));
    let (addr, size) = {
        let f = hdf5::File::open(&path).unwrap();
        let ds = f.dataset("data/demo_1/obs/agentview_image").unwrap();
        let info = ds.chunk_info(1).unwrap();
        (info.addr, info.size)
    };
    let mut bytes = std::fs::read(&path).unwrap();
    for b in &mut bytes[addr as usize + 2..(addr + size) as usize] {
        *b = !*b;
    }
    std::fs::write(&path, bytes).unwrap();
    let mut source = Hdf5Source::open(&path, &layout(false)).unwrap();
    assert!(source.next().unwrap().is_ok());
    let err = source.next().unwrap().unwrap_err().to_string();
    assert!(
        err.contains("data/demo_1/obs/agentview_image") && err.contains("corrupt.hdf5"),
        "{err}"
    );
}
