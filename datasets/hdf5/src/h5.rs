//! The thin layer over libhdf5 (through hdf5-metno): a file opened by path, and its datasets
//! and attributes read by HDF5 path. Every failure is an [`Error`] that names the file and the
//! path; numeric datasets of any integer or float type are converted to `f32` by libhdf5.

use std::path::{Path, PathBuf};

use hdf5::types::{FixedAscii, FixedUnicode, TypeDescriptor, VarLenAscii, VarLenUnicode};

use crate::error::{Error, Result};

/// Longest fixed-length string read (variable-length ones have no limit).
const FIXED_STRING_MAX: usize = 1 << 16;
/// Fixed-length strings up to this length are read into buffers of this size.
const SHORT_STRING: usize = 256;

/// A numeric dataset read frame by frame: `rows` rows of `width` values each (every dimension
/// after the first flattened, row-major), with the dataset's own shape.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Rows {
    /// Number of rows (the first dimension).
    pub rows: usize,
    /// Values per row (the product of the other dimensions; 1 for a 1-D dataset).
    pub width: usize,
    /// The values, row-major.
    pub data: Vec<f32>,
}

impl Rows {
    /// Row `i`.
    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.width..(i + 1) * self.width]
    }
}

/// An HDF5 file open for reading.
pub(crate) struct H5 {
    path: PathBuf,
    file: hdf5::File,
}

impl std::fmt::Debug for H5 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("H5").field("path", &self.path).finish()
    }
}

impl H5 {
    /// Opens `path` read-only.
    pub fn open(path: &Path) -> Result<Self> {
        if let Err(source) = std::fs::metadata(path) {
            return Err(Error::Io {
                path: path.to_path_buf(),
                source,
            });
        }
        let file = hdf5::File::open(path).map_err(|e| Error::Open {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
        })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The open file.
    pub fn file(&self) -> &hdf5::File {
        &self.file
    }

    /// An error about `object` with `message`.
    pub fn value_error(&self, object: &str, message: impl Into<String>) -> Error {
        Error::Value {
            path: self.path.clone(),
            object: object.to_string(),
            message: message.into(),
        }
    }

    /// A shape error about `object`.
    pub fn shape_error(&self, object: &str, expected: String, actual: Vec<usize>) -> Error {
        Error::Shape {
            path: self.path.clone(),
            object: object.to_string(),
            expected,
            actual,
        }
    }

    /// The missing-object error for `object`, listing what its parent group holds.
    fn missing(&self, object: &str) -> Error {
        let parent = object.rsplit_once('/').map_or("", |(p, _)| p);
        let present = self.members(parent).unwrap_or_default();
        Error::Missing {
            path: self.path.clone(),
            object: object.to_string(),
            present,
        }
    }

    /// True when every component of `object` exists (a group or dataset path).
    pub fn exists(&self, object: &str) -> bool {
        let mut prefix = String::new();
        for part in object.split('/').filter(|p| !p.is_empty()) {
            if !prefix.is_empty() {
                prefix.push('/');
            }
            prefix.push_str(part);
            if !self.file.link_exists(&prefix) {
                return false;
            }
        }
        true
    }

    /// The group at `object` (`""` is the root group).
    pub fn group(&self, object: &str) -> Result<hdf5::Group> {
        if object.is_empty() || object == "/" {
            return Ok((*self.file).clone());
        }
        if !self.exists(object) {
            return Err(self.missing(object));
        }
        self.file
            .group(object)
            .map_err(|e| self.value_error(object, format!("not a group: {e}")))
    }

    /// The names of the members of the group at `object`, sorted by libhdf5 (by name).
    pub fn members(&self, object: &str) -> Result<Vec<String>> {
        self.group(object)?
            .member_names()
            .map_err(|e| self.value_error(object, format!("cannot list the group: {e}")))
    }

    /// The dataset at `object`.
    pub fn dataset(&self, object: &str) -> Result<hdf5::Dataset> {
        if !self.exists(object) {
            return Err(self.missing(object));
        }
        self.file
            .dataset(object)
            .map_err(|e| self.value_error(object, format!("not a dataset: {e}")))
    }

    /// The shape of the dataset at `object`.
    pub fn shape(&self, object: &str) -> Result<Vec<usize>> {
        Ok(self.dataset(object)?.shape())
    }

    /// The numeric dataset at `object` as rows, checking its first dimension against `rows`
    /// and its flattened width against `width` where given, and every value finite.
    pub fn read_rows(
        &self,
        object: &str,
        rows: Option<usize>,
        width: Option<usize>,
    ) -> Result<Rows> {
        let ds = self.dataset(object)?;
        let shape = ds.shape();
        let expected = || {
            let r = rows.map_or("T".to_string(), |r| r.to_string());
            match width {
                Some(w) => format!("({r}, ...) with {w} values per row"),
                None => format!("({r}, ...)"),
            }
        };
        let Some(&n) = shape.first() else {
            return Err(self.shape_error(object, expected(), shape));
        };
        let w: usize = shape[1..].iter().product();
        if rows.is_some_and(|r| r != n) || width.is_some_and(|x| x != w) || w == 0 {
            return Err(self.shape_error(object, expected(), shape));
        }
        self.numeric(object, &ds)?;
        let data: Vec<f32> = ds
            .read_raw::<f32>()
            .map_err(|e| self.value_error(object, format!("cannot read as numbers: {e}")))?;
        if let Some(p) = data.iter().position(|v| !v.is_finite()) {
            return Err(self.value_error(
                object,
                format!(
                    "non-finite value {} at row {}, column {}",
                    data[p],
                    p / w,
                    p % w
                ),
            ));
        }
        Ok(Rows {
            rows: n,
            width: w,
            data,
        })
    }

    /// The 1-D integer dataset at `object` (AgiBot World's timestamps and action indices).
    pub fn read_i64(&self, object: &str) -> Result<Vec<i64>> {
        let ds = self.dataset(object)?;
        let shape = ds.shape();
        if shape.len() != 1 {
            return Err(self.shape_error(object, "(N,)".into(), shape));
        }
        match ds.dtype().and_then(|t| t.to_descriptor()) {
            Ok(TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_)) => {}
            Ok(other) => {
                return Err(self.value_error(object, format!("dtype {other:?}, expected integers")));
            }
            Err(e) => return Err(self.value_error(object, format!("unreadable dtype: {e}"))),
        }
        ds.read_raw::<i64>()
            .map_err(|e| self.value_error(object, format!("cannot read as integers: {e}")))
    }

    /// Checks that the image dataset at `object` holds `uint8` values (read by
    /// [`H5::read_image_frames`]).
    pub fn check_u8_images(&self, object: &str, ds: &hdf5::Dataset) -> Result<()> {
        match ds.dtype().and_then(|t| t.to_descriptor()) {
            Ok(TypeDescriptor::Unsigned(hdf5::types::IntSize::U1)) => Ok(()),
            Ok(other) => Err(self.value_error(
                object,
                format!("images must be uint8 (height, width, RGB); the dtype is {other:?}"),
            )),
            Err(e) => Err(self.value_error(object, format!("unreadable dtype: {e}"))),
        }
    }

    /// `[height, width, 3]` of an image dataset of shape `(rows, height, width, 3)`.
    pub fn image_shape(
        &self,
        object: &str,
        shape: &[usize],
        rows: Option<usize>,
    ) -> Result<[usize; 3]> {
        match shape {
            [n, h, w, 3] if rows.is_none_or(|r| r == *n) && *h > 0 && *w > 0 => Ok([*h, *w, 3]),
            _ => Err(self.shape_error(
                object,
                format!(
                    "({}, height, width, 3) uint8 RGB images",
                    rows.map_or("T".to_string(), |r| r.to_string())
                ),
                shape.to_vec(),
            )),
        }
    }

    fn numeric(&self, object: &str, ds: &hdf5::Dataset) -> Result<()> {
        match ds.dtype().and_then(|t| t.to_descriptor()) {
            Ok(
                TypeDescriptor::Integer(_)
                | TypeDescriptor::Unsigned(_)
                | TypeDescriptor::Float(_)
                | TypeDescriptor::Boolean,
            ) => Ok(()),
            Ok(other) => Err(self.value_error(object, format!("dtype {other:?} is not numeric"))),
            Err(e) => Err(self.value_error(object, format!("unreadable dtype: {e}"))),
        }
    }

    fn location(&self, object: &str) -> Result<hdf5::Location> {
        if object.is_empty() || object == "/" {
            return Ok((**self.file).clone());
        }
        if !self.exists(object) {
            return Err(self.missing(object));
        }
        match self.file.group(object) {
            Ok(g) => Ok((*g).clone()),
            Err(_) => Ok((**self.dataset(object)?).clone()),
        }
    }

    /// The string attribute `name` of `object`, or `None` when it has none by that name.
    /// Variable-length and fixed-length strings, ASCII or UTF-8, are accepted (h5py writes a
    /// Python `str` as variable-length UTF-8, a numpy `bytes_` as fixed-length ASCII).
    pub fn attr_string_opt(&self, object: &str, name: &str) -> Result<Option<String>> {
        let loc = self.location(object)?;
        let what = format!("{object}@{name}");
        if !loc
            .attr_names()
            .is_ok_and(|names| names.iter().any(|n| n == name))
        {
            return Ok(None);
        }
        let attr = loc
            .attr(name)
            .map_err(|e| self.value_error(&what, format!("cannot open: {e}")))?;
        if attr.ndim() != 0 && attr.size() != 1 {
            return Err(self.value_error(
                &what,
                format!("expected one string, found shape {:?}", attr.shape()),
            ));
        }
        let text = self
            .strings(&attr, &what)?
            .into_iter()
            .next()
            .unwrap_or_default();
        Ok(Some(text))
    }

    /// The 1-D string dataset at `object` (robomimic's `mask/<filter key>` lists).
    pub fn read_strings(&self, object: &str) -> Result<Vec<String>> {
        let ds = self.dataset(object)?;
        if ds.ndim() != 1 {
            return Err(self.shape_error(object, "(N,) strings".into(), ds.shape()));
        }
        self.strings(&ds, object)
    }

    /// Every string of a dataset or attribute, whatever its string type: variable-length or
    /// fixed-length, ASCII or UTF-8 (h5py writes a Python `str` as variable-length UTF-8, numpy
    /// `bytes_` as fixed-length ASCII).
    fn strings(&self, c: &hdf5::Container, what: &str) -> Result<Vec<String>> {
        let desc = c
            .dtype()
            .and_then(|t| t.to_descriptor())
            .map_err(|e| self.value_error(what, format!("unreadable dtype: {e}")))?;
        let read_err = |e: hdf5::Error| self.value_error(what, format!("cannot read: {e}"));
        fn text<T: hdf5::H5Type, S: AsRef<str>>(
            c: &hdf5::Container,
            f: impl Fn(&T) -> S,
        ) -> hdf5::Result<Vec<String>> {
            Ok(c.read_raw::<T>()?
                .iter()
                .map(|s| f(s).as_ref().trim_end_matches('\0').to_string())
                .collect())
        }
        let out = match desc {
            TypeDescriptor::VarLenUnicode => text(c, |s: &VarLenUnicode| s.as_str().to_string()),
            TypeDescriptor::VarLenAscii => text(c, |s: &VarLenAscii| s.as_str().to_string()),
            TypeDescriptor::FixedAscii(n) if n <= SHORT_STRING => {
                text(c, |s: &FixedAscii<SHORT_STRING>| s.as_str().to_string())
            }
            TypeDescriptor::FixedUnicode(n) if n <= SHORT_STRING => {
                text(c, |s: &FixedUnicode<SHORT_STRING>| s.as_str().to_string())
            }
            TypeDescriptor::FixedAscii(n) if n <= FIXED_STRING_MAX => {
                text(c, |s: &FixedAscii<FIXED_STRING_MAX>| s.as_str().to_string())
            }
            TypeDescriptor::FixedUnicode(n) if n <= FIXED_STRING_MAX => {
                text(c, |s: &FixedUnicode<FIXED_STRING_MAX>| {
                    s.as_str().to_string()
                })
            }
            other => {
                return Err(self.value_error(what, format!("dtype {other:?}, expected strings")));
            }
        };
        out.map_err(read_err)
    }

    /// The numeric scalar attribute `name` of `object`, or `None` when absent.
    pub fn attr_f64_opt(&self, object: &str, name: &str) -> Result<Option<f64>> {
        let loc = self.location(object)?;
        if !loc
            .attr_names()
            .is_ok_and(|names| names.iter().any(|n| n == name))
        {
            return Ok(None);
        }
        let what = format!("{object}@{name}");
        let attr = loc
            .attr(name)
            .map_err(|e| self.value_error(&what, format!("cannot open: {e}")))?;
        let v = attr
            .read_raw::<f64>()
            .map_err(|e| self.value_error(&what, format!("not a number: {e}")))?;
        match v.as_slice() {
            [x] => Ok(Some(*x)),
            _ => Err(self.value_error(&what, format!("expected one number, found {}", v.len()))),
        }
    }
}
