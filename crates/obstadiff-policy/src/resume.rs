//! The `resume.bin` container both trainers write after every epoch: a 16-byte tag naming
//! the trainer, the little-endian length of a JSON header (counters, configs, log), the
//! header, then the binary blobs (weights, optimiser state) whose sizes the header holds.
//! The weights are burn module records ([`record_bytes`], [`load_record`]).

use std::path::Path;

use burn::module::Module;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use obstadiff_core::config::write_atomic;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::{Error, Result};

/// Writes `tag`, `header` and `blobs` to `path`, atomically.
pub(crate) fn write_resume<H: Serialize>(
    path: &Path,
    tag: &[u8; 16],
    header: &H,
    blobs: &[Vec<u8>],
) -> Result<()> {
    let header = serde_json::to_vec(header).map_err(|e| Error::Data(e.to_string()))?;
    let mut file =
        Vec::with_capacity(24 + header.len() + blobs.iter().map(Vec::len).sum::<usize>());
    file.extend_from_slice(tag);
    file.extend_from_slice(&(header.len() as u64).to_le_bytes());
    file.extend_from_slice(&header);
    for b in blobs {
        file.extend_from_slice(b);
    }
    write_atomic(path, &file)?;
    Ok(())
}

/// Reads a file of [`write_resume`]: its header, and the blobs cut by `blob_sizes(header)`.
/// A wrong tag is "not `what`"; a short file names the part that is missing.
pub(crate) fn read_resume<H: DeserializeOwned>(
    path: &Path,
    tag: &[u8; 16],
    what: &str,
    blob_sizes: impl Fn(&H) -> Vec<usize>,
) -> Result<(H, Vec<Vec<u8>>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let bad = |m: &str| Error::checkpoint(path, m);
    if bytes.get(..16) != Some(&tag[..]) {
        return Err(bad(&format!("not {what}")));
    }
    let n = bytes
        .get(16..24)
        .and_then(|b| b.try_into().ok())
        .map(|b| u64::from_le_bytes(b) as usize)
        .ok_or_else(|| bad("truncated"))?;
    let header = bytes
        .get(24..24 + n)
        .ok_or_else(|| bad("truncated header"))?;
    let state: H = serde_json::from_slice(header).map_err(|e| bad(&e.to_string()))?;
    let mut off = 24 + n;
    let mut blobs = Vec::new();
    for size in blob_sizes(&state) {
        let blob = bytes
            .get(off..off + size)
            .ok_or_else(|| bad("truncated blob"))?;
        blobs.push(blob.to_vec());
        off += size;
    }
    Ok((state, blobs))
}

/// The weights of `model` as a burn record blob.
pub(crate) fn record_bytes<M: Module>(model: M) -> Result<Vec<u8>> {
    let bytes = model
        .into_record()
        .into_bytes()
        .map_err(|e| Error::Data(format!("serialising weights: {e:?}")))?;
    Ok(bytes.to_vec())
}

/// `model` with the weights of a [`record_bytes`] blob read from the resume file `path`.
pub(crate) fn load_record<M: Module>(path: &Path, model: M, bytes: &[u8]) -> Result<M> {
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))
        .map_err(|e| Error::checkpoint(path, format!("{e:?}")))?;
    model
        .try_load_record(record)
        .map_err(|e| Error::checkpoint(path, format!("{e:?}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_bad_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("resume.bin");
        let tag = b"OBSTADIFF-TEST01";
        let blobs = vec![vec![1u8, 2, 3], vec![9u8; 5]];
        write_resume(&path, tag, &vec![3usize, 5], &blobs).unwrap();
        let (sizes, got) =
            read_resume::<Vec<usize>>(&path, tag, "a test file", Clone::clone).unwrap();
        assert_eq!((sizes, got), (vec![3, 5], blobs));

        let e = read_resume::<Vec<usize>>(&path, b"OBSTADIFF-OTHER1", "a test file", Clone::clone)
            .unwrap_err();
        assert!(e.to_string().contains("not a test file"), "{e}");
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 1]).unwrap();
        let e = read_resume::<Vec<usize>>(&path, tag, "a test file", Clone::clone).unwrap_err();
        assert!(e.to_string().contains("truncated blob"), "{e}");
    }
}
