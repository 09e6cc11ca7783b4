//! JSON helpers: every error names the file, the JSON path of the field and the expectation.

use anyhow::{Context, Result};
use serde::Serialize;
use serde_json::{Map, Value};
use std::path::Path;

// ---------------------------------------------------------------------------------------
// JSON helpers: every error names the file, the JSON path of the field and the expectation.

/// A JSON value for an error message, cut short.
pub(super) fn shown(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 60 {
        format!("{}...", s.chars().take(57).collect::<String>())
    } else {
        s
    }
}

pub(super) fn read_json(path: &Path) -> Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
    parse_text(&text, path)
}

/// The text of a JSON file as a value; errors name `path` and say what a syntax error most
/// likely means (see [`crate::data::fields::syntax_hint`]).
pub(super) fn parse_text(text: &str, path: &Path) -> Result<Value> {
    serde_json::from_str(text).map_err(|e| {
        let hint = crate::data::fields::syntax_hint(text, &e);
        anyhow::Error::new(e).context(format!("{}: not valid JSON{hint}", path.display()))
    })
}

pub(super) struct Ctx<'a> {
    pub(super) file: &'a Path,
}

impl Ctx<'_> {
    pub(super) fn err(&self, at: &str, expected: &str, got: Option<&Value>) -> anyhow::Error {
        match got {
            Some(v) => anyhow::anyhow!("{}: {at}: expected {expected}, got {}", self.file.display(), shown(v)),
            None => anyhow::anyhow!("{}: {at}: missing; expected {expected}", self.file.display()),
        }
    }

    pub(super) fn field<'v>(&self, obj: &'v Value, at: &str, key: &str, expected: &str) -> Result<&'v Value> {
        obj.get(key).ok_or_else(|| self.err(&join(at, key), expected, None))
    }

    pub(super) fn object<'v>(&self, v: &'v Value, at: &str) -> Result<&'v Map<String, Value>> {
        v.as_object().ok_or_else(|| self.err(at, "an object", Some(v)))
    }

    pub(super) fn array<'v>(&self, v: &'v Value, at: &str) -> Result<&'v Vec<Value>> {
        v.as_array().ok_or_else(|| self.err(at, "an array", Some(v)))
    }

    pub(super) fn number(&self, v: &Value, at: &str) -> Result<f64> {
        match v.as_f64() {
            Some(x) if x.is_finite() => Ok(x),
            _ => Err(self.err(at, "a finite number", Some(v))),
        }
    }

    pub(super) fn positive(&self, v: &Value, at: &str) -> Result<f64> {
        match v.as_f64() {
            Some(x) if x.is_finite() && x > 0.0 => Ok(x),
            _ => Err(self.err(at, "a number > 0", Some(v))),
        }
    }

    /// A whole number >= 1 (640 and 640.0 both accepted).
    pub(super) fn size(&self, v: &Value, at: &str) -> Result<u32> {
        match v.as_f64() {
            Some(x) if x >= 1.0 && x <= u32::MAX as f64 && x.fract() == 0.0 => Ok(x as u32),
            _ => Err(self.err(at, "a whole number > 0", Some(v))),
        }
    }

    pub(super) fn numbers<const N: usize>(&self, v: &Value, at: &str) -> Result<[f64; N]> {
        let what = format!("an array of {N} finite numbers");
        let a = v.as_array().filter(|a| a.len() == N).ok_or_else(|| self.err(at, &what, Some(v)))?;
        let mut out = [0.0; N];
        for (i, x) in a.iter().enumerate() {
            out[i] = self.number(x, &format!("{at}[{i}]"))?;
        }
        Ok(out)
    }

    pub(super) fn string<'v>(&self, v: &'v Value, at: &str) -> Result<&'v str> {
        v.as_str().ok_or_else(|| self.err(at, "a string", Some(v)))
    }
}

pub(super) fn join(at: &str, key: &str) -> String {
    if at.is_empty() {
        key.to_string()
    } else {
        format!("{at}.{key}")
    }
}


/// Pretty JSON with DREAM's one-space indent.
pub(super) fn to_pretty<T: Serialize>(v: &T) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut ser = serde_json::Serializer::with_formatter(&mut out, serde_json::ser::PrettyFormatter::with_indent(b" "));
    v.serialize(&mut ser).context("cannot encode JSON")?;
    Ok(out)
}

