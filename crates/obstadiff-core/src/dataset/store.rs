//! The Zarr layer: array specifications, creation, checked opening, appending and reading
//! of time-major arrays through `zarrs`. Every error names the array it concerns.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use zarrs::array::codec::ZstdCodec;
use zarrs::array::{Array, ArrayBuilder, ArrayError, ArraySubset, CodecOptions, DataType, Element};
use zarrs::array::{ElementOwned, data_type};
use zarrs::filesystem::FilesystemStore;
use zarrs::group::GroupBuilder;
use zarrs::storage::ReadableStorageTraits;
use zarrs::storage::storage_adapter::atomic_write::AtomicWriteStorageAdapter;

use super::manifest::Resolution;
use crate::{Error, Result};

/// The store every dataset goes through: each value is written to `<key>.tmp` and renamed.
pub(crate) type Store = AtomicWriteStorageAdapter<FilesystemStore>;

/// zstd level: a fast setting with most of the gain on images.
const ZSTD_LEVEL: i32 = 3;

/// Opens the store rooted at `dir` (which must exist).
pub(crate) fn open_store(dir: &Path) -> Result<Arc<Store>> {
    let fs = FilesystemStore::new(dir).map_err(|e| Error::parse(dir, e))?;
    Ok(Arc::new(AtomicWriteStorageAdapter::new(Arc::new(fs))))
}

/// Writes the metadata of an (empty) group at `path`, e.g. `/data`.
pub(crate) fn create_group(store: &Arc<Store>, root: &Path, path: &str) -> Result<()> {
    let group = GroupBuilder::new()
        .build(store.clone(), path)
        .map_err(|e| Error::parse(root.join(path.trim_start_matches('/')), e))?;
    group
        .store_metadata()
        .map_err(|e| Error::parse(root.join(path.trim_start_matches('/')), e))
}

/// A per-step key of the ReplayBuffer layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Key {
    Rgb,
    Depth,
    Seg,
    TargetBox,
    EePose,
    Action,
}

impl Key {
    pub const ALL: [Key; 6] = [
        Key::Rgb,
        Key::Depth,
        Key::Seg,
        Key::TargetBox,
        Key::EePose,
        Key::Action,
    ];

    /// The array name under `data/`.
    pub fn name(self) -> &'static str {
        match self {
            Key::Rgb => "rgb",
            Key::Depth => "depth",
            Key::Seg => "seg",
            Key::TargetBox => "target_box",
            Key::EePose => "ee_pose",
            Key::Action => "action",
        }
    }

    /// Zarr (and numpy) data type name.
    pub fn dtype(self) -> &'static str {
        match self {
            Key::Rgb | Key::Seg => "uint8",
            Key::Depth => "uint16",
            Key::TargetBox => "float32",
            Key::EePose | Key::Action => "float64",
        }
    }

    /// Shape of one row.
    pub fn row_shape(self, res: Resolution) -> Vec<u64> {
        let (h, w) = (u64::from(res.height), u64::from(res.width));
        match self {
            Key::Rgb => vec![h, w, 3],
            Key::Depth | Key::Seg => vec![h, w],
            Key::TargetBox => vec![4],
            Key::EePose | Key::Action => vec![7],
        }
    }

    /// Rows per chunk: a few dozen frames for images, many rows for low-dim keys.
    pub fn chunk_rows(self) -> u64 {
        match self {
            Key::Rgb | Key::Depth | Key::Seg => 32,
            Key::TargetBox | Key::EePose | Key::Action => 1024,
        }
    }

    pub(crate) fn spec(self, group: &str, res: Resolution) -> Spec {
        Spec {
            path: format!("{group}data/{}", self.name()),
            dtype: self.dtype(),
            row_shape: self.row_shape(res),
            chunk_rows: self.chunk_rows(),
        }
    }
}

/// What an array must be: path (without leading `/`), dtype, row shape, chunk length.
#[derive(Clone, Debug)]
pub(crate) struct Spec {
    pub path: String,
    pub dtype: &'static str,
    pub row_shape: Vec<u64>,
    pub chunk_rows: u64,
}

impl Spec {
    /// A time-major array that is not a per-step key (`episode_ends`, `g0`, `start_pose`).
    pub fn other(path: &str, dtype: &'static str, row_shape: Vec<u64>, chunk_rows: u64) -> Self {
        Self {
            path: path.to_string(),
            dtype,
            row_shape,
            chunk_rows,
        }
    }

    fn data_type(&self) -> DataType {
        match self.dtype {
            "uint8" => data_type::uint8(),
            "uint16" => data_type::uint16(),
            "int64" => data_type::int64(),
            "float32" => data_type::float32(),
            _ => data_type::float64(),
        }
    }

    fn row_len(&self) -> usize {
        self.row_shape.iter().product::<u64>() as usize
    }
}

/// An open array of the dataset with its spec.
pub(crate) struct Column {
    pub spec: Spec,
    array: Array<Store>,
    /// `DIR/<path>`, named in errors.
    fs_path: PathBuf,
}

impl Column {
    /// Names the array by its folder, e.g. `DIR/data/rgb: …`.
    fn err(fs_path: &Path, what: impl std::fmt::Display) -> Error {
        Error::parse(fs_path, what)
    }

    pub fn error(&self, what: impl std::fmt::Display) -> Error {
        Self::err(&self.fs_path, what)
    }

    /// Creates an empty array (0 rows) and writes its metadata.
    pub fn create(store: &Arc<Store>, root: &Path, spec: Spec) -> Result<Self> {
        let fs_path = root.join(&spec.path);
        let mut shape = vec![0];
        shape.extend_from_slice(&spec.row_shape);
        let mut chunks = vec![spec.chunk_rows];
        chunks.extend_from_slice(&spec.row_shape);
        let fill: zarrs::array::FillValue = match spec.dtype {
            "uint8" => 0u8.into(),
            "uint16" => 0u16.into(),
            "int64" => 0i64.into(),
            "float32" => f32::NAN.into(),
            _ => f64::NAN.into(),
        };
        let array = ArrayBuilder::new(shape, chunks, spec.data_type(), fill)
            .bytes_to_bytes_codecs(vec![Arc::new(ZstdCodec::new(ZSTD_LEVEL, true))])
            .build(store.clone(), &format!("/{}", spec.path))
            .map_err(|e| Self::err(&fs_path, e))?;
        array.store_metadata().map_err(|e| Self::err(&fs_path, e))?;
        Ok(Self {
            spec,
            array,
            fs_path,
        })
    }

    /// Opens an array and checks its dtype, row shape and that it holds `min_rows` rows.
    pub fn open(store: &Arc<Store>, root: &Path, spec: Spec, min_rows: u64) -> Result<Self> {
        let fs_path = root.join(&spec.path);
        let e = |what: String| Self::err(&fs_path, what);
        if !fs_path.join("zarr.json").is_file() {
            return Err(e("missing (no zarr.json)".into()));
        }
        let array = Array::open(store.clone(), &format!("/{}", spec.path))
            .map_err(|err| e(format!("cannot open: {err}")))?;
        if array.data_type() != &spec.data_type() {
            return Err(e(format!(
                "dtype is {}, expected {}",
                array.data_type(),
                spec.dtype
            )));
        }
        let shape = array.shape();
        if shape.len() != spec.row_shape.len() + 1 || shape[1..] != spec.row_shape[..] {
            return Err(e(format!(
                "shape is {shape:?}, expected (N, {})",
                spec.row_shape
                    .iter()
                    .map(u64::to_string)
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
        if shape[0] < min_rows {
            return Err(e(format!(
                "has {} rows but the manifest commits {min_rows}",
                shape[0]
            )));
        }
        Ok(Self {
            spec,
            array,
            fs_path,
        })
    }

    pub fn rows(&self) -> u64 {
        self.array.shape()[0]
    }

    /// Chunk shape of the first chunk (the grid is regular).
    pub fn chunk_shape(&self) -> Vec<u64> {
        self.array
            .chunk_shape(&vec![0; self.array.dimensionality()])
            .map(|c| c.iter().map(|d| d.get()).collect())
            .unwrap_or_default()
    }

    fn shape_with_rows(&self, rows: u64) -> Vec<u64> {
        let mut shape = vec![rows];
        shape.extend_from_slice(&self.spec.row_shape);
        shape
    }

    /// Sets the row count (cuts off uncommitted rows) and writes the metadata.
    pub fn set_rows(&mut self, rows: u64) -> Result<()> {
        if rows == self.rows() {
            return Ok(());
        }
        let shape = self.shape_with_rows(rows);
        let resized = self.array.set_shape(shape).map(|_| ());
        resized.map_err(|e| self.error(e))?;
        self.array.store_metadata().map_err(|e| self.error(e))
    }

    /// Appends whole rows: chunks first, then the grown shape.
    pub fn append<T: Element>(&mut self, values: &[T]) -> Result<()> {
        let row = self.spec.row_len();
        if row == 0 || !values.len().is_multiple_of(row) {
            return Err(self.error(format!(
                "{} values are not whole rows of {row}",
                values.len()
            )));
        }
        let old = self.rows();
        let new = old + (values.len() / row) as u64;
        if new == old {
            return Ok(());
        }
        let shape = self.shape_with_rows(new);
        let resized = self.array.set_shape(shape).map(|_| ());
        resized.map_err(|e| self.error(e))?;
        let mut start = vec![0; self.spec.row_shape.len() + 1];
        start[0] = old;
        let subset = ArraySubset::new_with_start_shape(start, self.shape_with_rows(new - old))
            .map_err(|e| self.error(e))?;
        // Every chunk is written, even an all-zero one, so that a missing chunk file is
        // detectably an error rather than silently the fill value.
        let options = CodecOptions::default().with_store_empty_chunks(true);
        self.array
            .store_array_subset_opt(&subset, values, &options)
            .map_err(|e| self.error(format!("cannot write rows {old}..{new}: {e}")))?;
        self.array.store_metadata().map_err(|e| self.error(e))
    }

    /// Reads `rows` (row-major, flattened), checking that every chunk file exists.
    pub fn read<T: ElementOwned>(&self, rows: Range<u64>) -> Result<Vec<T>> {
        if rows.end > self.rows() || rows.start > rows.end {
            return Err(self.error(format!(
                "rows {}..{} are outside its {} rows",
                rows.start,
                rows.end,
                self.rows()
            )));
        }
        if rows.is_empty() {
            return Ok(Vec::new());
        }
        let mut start = vec![0; self.spec.row_shape.len() + 1];
        start[0] = rows.start;
        let subset =
            ArraySubset::new_with_start_shape(start, self.shape_with_rows(rows.end - rows.start))
                .map_err(|e| self.error(e))?;
        self.check_chunks_exist(&subset)?;
        self.array
            .retrieve_array_subset::<Vec<T>>(&subset)
            .map_err(|e| self.find_bad_chunk::<T>(&subset, e))
    }

    /// After a failed read, decodes the chunks one by one to name the bad one.
    fn find_bad_chunk<T: ElementOwned>(&self, subset: &ArraySubset, e: ArrayError) -> Error {
        let chunks = match self.array.chunks_in_array_subset(subset) {
            Ok(Some(c)) => c,
            _ => return self.error(format!("cannot read: {e}")),
        };
        for idx in chunks.indices() {
            if let Err(chunk_err) = self.array.retrieve_chunk::<Vec<T>>(&idx) {
                return self.error(format!(
                    "chunk file {} is truncated or corrupt: {chunk_err}",
                    self.array.chunk_key(&idx)
                ));
            }
        }
        self.error(format!("cannot read: {e}"))
    }

    fn check_chunks_exist(&self, subset: &ArraySubset) -> Result<()> {
        let chunks = self
            .array
            .chunks_in_array_subset(subset)
            .map_err(|e| self.error(e))?
            .ok_or_else(|| self.error("cannot find the chunks of a subset"))?;
        let store = self.array.storage();
        for idx in chunks.indices() {
            let key = self.array.chunk_key(&idx);
            let present = store
                .size_key(&key)
                .map_err(|e| self.error(format!("chunk {key}: {e}")))?;
            if present.is_none() {
                return Err(self.error(format!("chunk file {key} is missing")));
            }
        }
        Ok(())
    }
}
