//! Presets and overrides: a TOML document, `--set a.b.c=value` assignments applied to it,
//! then deserialised into the caller's typed config (which should deny unknown fields so
//! that a misspelt key is an error, not a silent default). Also the atomic file write
//! every later-needed output goes through.

use std::path::Path;

use serde::de::DeserializeOwned;
use toml::{Table, Value};

use crate::{Error, Result};

/// Applies one `dotted.key=value` assignment. The value is parsed as a TOML value
/// (`3`, `1e-4`, `true`, `[64, 128]`, `"text"`); anything that does not parse is taken as
/// a bare string. Intermediate tables are created as needed.
pub fn apply_override(doc: &mut Table, assignment: &str) -> Result<()> {
    let (key, raw) = assignment.split_once('=').ok_or_else(|| {
        Error::Config(format!(
            "override {assignment:?} must be written key=value, e.g. train.epochs=10"
        ))
    })?;
    let key = key.trim();
    let parts: Vec<&str> = key.split('.').map(str::trim).collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(Error::Config(format!(
            "override key {key:?} has an empty part"
        )));
    }
    let value = parse_value(raw.trim());
    let (last, parents) = parts.split_last().expect("split yields at least one part");
    let mut table = doc;
    for (i, p) in parents.iter().enumerate() {
        let entry = table
            .entry(p.to_string())
            .or_insert_with(|| Value::Table(Table::new()));
        table = entry.as_table_mut().ok_or_else(|| {
            Error::Config(format!(
                "override {key:?}: {} is a value, not a section",
                parts[..=i].join(".")
            ))
        })?;
    }
    if let Some(Value::Table(_)) = table.get(*last) {
        return Err(Error::Config(format!(
            "override {key:?} names a whole section; set one of its keys"
        )));
    }
    table.insert(last.to_string(), value);
    Ok(())
}

fn parse_value(raw: &str) -> Value {
    format!("v = {raw}")
        .parse::<Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| Value::String(raw.to_string()))
}

/// Parses a TOML document and applies the overrides.
/// `origin` names the document in error messages (a file path or a preset name).
pub fn resolve_table(text: &str, origin: &str, overrides: &[String]) -> Result<Table> {
    let mut doc: Table = text
        .parse()
        .map_err(|e| Error::Config(format!("{origin}: {e}")))?;
    for o in overrides {
        apply_override(&mut doc, o)?;
    }
    Ok(doc)
}

/// Deserialises a resolved document into the caller's typed config.
pub fn deserialize<T: DeserializeOwned>(doc: Table, origin: &str) -> Result<T> {
    T::deserialize(doc).map_err(|e| Error::Config(format!("{origin} (after overrides): {e}")))
}

/// Parses a TOML document, applies the overrides and deserialises it.
pub fn resolve<T: DeserializeOwned>(text: &str, origin: &str, overrides: &[String]) -> Result<T> {
    deserialize(resolve_table(text, origin, overrides)?, origin)
}

/// Writes a file so that readers see either the old or the new content, never a part:
/// a temporary file in the same folder, flushed, then renamed over the target.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = path
        .file_name()
        .ok_or_else(|| Error::InvalidValue(format!("{} is not a file path", path.display())))?;
    let tmp = dir.join(format!(
        ".{}.tmp{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Cfg {
        train: Train,
    }

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Train {
        epochs: u32,
        lr: f64,
        dims: Vec<u32>,
        name: String,
    }

    const DOC: &str = "[train]\nepochs = 5\nlr = 1e-4\ndims = [1, 2]\nname = \"a\"\n";

    #[test]
    fn overrides_change_typed_values() {
        let c: Cfg = resolve(
            DOC,
            "test",
            &[
                "train.epochs=10".into(),
                "train.lr = 3e-4".into(),
                "train.dims=[64,128]".into(),
                "train.name=bare words".into(),
            ],
        )
        .unwrap();
        assert_eq!(
            c.train,
            Train {
                epochs: 10,
                lr: 3e-4,
                dims: vec![64, 128],
                name: "bare words".into()
            }
        );
    }

    #[test]
    fn bad_overrides_are_named() {
        let e = resolve::<Cfg>(DOC, "quick", &["train.epoch=10".into()]).unwrap_err();
        assert!(e.to_string().contains("epoch"), "{e}");
        let e = resolve::<Cfg>(DOC, "quick", &["train.epochs=ten".into()]).unwrap_err();
        assert!(e.to_string().contains("quick"), "{e}");
        assert!(resolve::<Cfg>(DOC, "q", &["noequals".into()]).is_err());
        assert!(resolve::<Cfg>(DOC, "q", &["train=3".into()]).is_err());
        assert!(resolve::<Cfg>(DOC, "q", &["train.epochs.x=3".into()]).is_err());
        assert!(resolve::<Cfg>(DOC, "q", &["a..b=3".into()]).is_err());
        assert!(
            resolve::<Cfg>("not toml [", "broken.toml", &[])
                .unwrap_err()
                .to_string()
                .contains("broken.toml")
        );
    }

    #[test]
    fn atomic_write_replaces_content() {
        let dir = std::env::temp_dir().join("obstadiff-config-test");
        let p = dir.join("sub/out.txt");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let leftovers: Vec<_> = std::fs::read_dir(p.parent().unwrap())
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .file_name()
                    .to_string_lossy()
                    .contains(".tmp")
            })
            .collect();
        assert!(leftovers.is_empty());
    }
}
