//! HDF5 demonstrations into stellar-data [`Episode`]s: the robomimic / LIBERO layout and
//! AgiBot World's, read through libhdf5 (the `hdf5-metno` binding, Debian's `libhdf5-dev`:
//! `scripts/hdf5-env.sh` installs it).
//!
//! - robomimic / LIBERO ([`robomimic`]): one file per task, `data/demo_N/{actions, obs/*,
//!   states, rewards, dones}`; the instruction from LIBERO's `data@problem_info`
//!   (`language_instruction`), else the environment's name in `data@env_args`; the rate from
//!   `env_args.env_kwargs.control_freq`. [`RobomimicLayout::libero`] reads LIBERO as LeRobot's
//!   LIBERO datasets hold it (8-d state, cameras `image` and `wrist_image` upright).
//! - AgiBot World ([`agibot`]): `task_info/task_<id>.json` and
//!   `proprio_stats/<task>/<episode>/proprio_stats.h5`; state and action are the G1's 14 arm
//!   joints and 2 grippers ([`AgibotLayout::g1`]); the camera videos under
//!   `observations/<task>/<episode>/videos/` are decoded by `stellar-video`, a frame per
//!   timestamp.
//!
//! [`Hdf5Source`] streams a file, a folder of files or an AgiBot World folder as an
//! [`EpisodeSource`](stellar_data::EpisodeSource) with the feature keys LeRobot uses
//! (`observation.state`, `action`, `observation.images.<camera>`). Anything missing, of the
//! wrong shape or dtype, or not finite is an [`Error`] naming the file and the HDF5 path.
//! Tested on files written by h5py in each layout, with AgiBot World's camera MP4s written by
//! the ffmpeg CLI (`tests/`, made by `python/write_fixtures.py`).
//!
//! [`Episode`]: stellar_data::Episode

pub mod agibot;
mod error;
mod frames;
mod h5;
pub mod robomimic;
mod source;

pub use agibot::{AgibotEpisode, AgibotLayout};
pub use error::{Error, Result};
pub use robomimic::{CameraKey, DemoFile, RobomimicLayout};
pub use source::{Hdf5Config, Hdf5Format, Hdf5Source, is_hdf5_dataset};
