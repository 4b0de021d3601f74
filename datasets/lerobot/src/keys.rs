//! LeRobot column keys and file layout constants (LeRobot's `utils/constants.py` and
//! `datasets/utils.py`), so no string literal for them appears elsewhere.

/// Proprioceptive state column.
pub const STATE: &str = "observation.state";
/// Action column.
pub const ACTION: &str = "action";
/// Seconds since episode start (float32).
pub const TIMESTAMP: &str = "timestamp";
/// Frame position within its episode (int64).
pub const FRAME_INDEX: &str = "frame_index";
/// Episode index of a frame (int64).
pub const EPISODE_INDEX: &str = "episode_index";
/// Global frame index over the dataset (int64).
pub const INDEX: &str = "index";
/// Task index of a frame (int64).
pub const TASK_INDEX: &str = "task_index";
/// Prefix of camera feature keys.
pub const IMAGES_PREFIX: &str = "observation.images.";

/// Image struct field holding encoded (PNG) bytes.
pub const IMAGE_BYTES: &str = "bytes";
/// Image struct field holding a file path (when bytes are absent).
pub const IMAGE_PATH: &str = "path";

/// Version string of the v3.0 layout.
pub const V30: &str = "v3.0";
/// Version string of the v2.1 layout.
pub const V21: &str = "v2.1";
/// Version string of the v2.0 layout (same files as v2.1, read the same way).
pub const V20: &str = "v2.0";

/// Dataset description file.
pub const INFO_PATH: &str = "meta/info.json";
/// Aggregated statistics file.
pub const STATS_PATH: &str = "meta/stats.json";
/// v3.0 task table.
pub const TASKS_PARQUET: &str = "meta/tasks.parquet";
/// v2.x task table.
pub const TASKS_JSONL: &str = "meta/tasks.jsonl";
/// v2.x episode table.
pub const EPISODES_JSONL: &str = "meta/episodes.jsonl";
/// v3.0 episode metadata folder.
pub const EPISODES_DIR: &str = "meta/episodes";
/// v3.0 episode metadata path template.
pub const EPISODES_PATH: &str =
    "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// v3.0 data path template.
pub const DATA_PATH_V30: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// v3.0 video path template.
pub const VIDEO_PATH_V30: &str =
    "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";

/// Task text column of the v3.0 task table (LeRobot writes it as the pandas index).
pub const TASK_PANDAS_INDEX: &str = "__index_level_0__";
/// Task text column/field name (v2.x jsonl, and some v3.0 writers).
pub const TASK: &str = "task";
/// Stellar's own column of the v3.0 task table: the task's name (a benchmark's or a file's,
/// e.g. `hammer-v3`, `libero_goal/open_the_middle_drawer_of_the_cabinet`), null when it has
/// none. LeRobot's loader reads the table with it (an extra column of the pandas frame).
pub const TASK_STELLAR_NAME: &str = "stellar/name";
/// Task list column of the v3.0 episode table.
pub const EPISODE_TASKS: &str = "tasks";
/// Episode length column.
pub const EPISODE_LENGTH: &str = "length";
/// Chunk of the data file holding an episode.
pub const EP_DATA_CHUNK: &str = "data/chunk_index";
/// File (within its chunk) holding an episode.
pub const EP_DATA_FILE: &str = "data/file_index";
/// First global frame index of an episode.
pub const EP_FROM_INDEX: &str = "dataset_from_index";
/// One past the last global frame index of an episode.
pub const EP_TO_INDEX: &str = "dataset_to_index";
/// Chunk of the episode-metadata file holding an episode's row.
pub const EP_META_CHUNK: &str = "meta/episodes/chunk_index";
/// File of the episode-metadata file holding an episode's row.
pub const EP_META_FILE: &str = "meta/episodes/file_index";
/// Stellar's own episode column: whether the demonstration succeeded.
pub const EP_STELLAR_SUCCESS: &str = "stellar/success";
/// Stellar's own episode column: JSON provenance (seed, simulator configuration).
pub const EP_STELLAR_METADATA: &str = "stellar/metadata";

/// Key of a camera feature from its camera name.
pub fn image_key(camera: &str) -> String {
    format!("{IMAGES_PREFIX}{camera}")
}

/// Camera name of a camera feature key (the key itself when it lacks the usual prefix).
pub fn camera_name(key: &str) -> &str {
    key.strip_prefix(IMAGES_PREFIX).unwrap_or(key)
}

/// Episode-table column of a video's chunk index.
pub fn ep_video_chunk(key: &str) -> String {
    format!("videos/{key}/chunk_index")
}

/// Episode-table column of a video's file index.
pub fn ep_video_file(key: &str) -> String {
    format!("videos/{key}/file_index")
}

/// Episode-table column of where an episode's frames start in its video file (seconds).
pub fn ep_video_from(key: &str) -> String {
    format!("videos/{key}/from_timestamp")
}

/// Episode-table column of where an episode's frames end in its video file (seconds).
pub fn ep_video_to(key: &str) -> String {
    format!("videos/{key}/to_timestamp")
}
