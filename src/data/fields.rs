//! JSON that names the field of a mistyped value: serde_json alone says "invalid type:
//! string, expected a boolean at line 1 column 20"; users need "field `ok`".

use serde::de::DeserializeOwned;

/// Parses `text` as `T`; an error names the field path (e.g. `pose.quaternion_xyzw`).
pub fn from_json<T: DeserializeOwned>(text: &str) -> anyhow::Result<T> {
    let mut de = serde_json::Deserializer::from_str(text);
    let v = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner();
        let hint = syntax_hint(text, &inner);
        if path.is_empty() || path == "." {
            anyhow::anyhow!("{inner}{hint}")
        } else {
            anyhow::anyhow!("field `{path}`: {inner}{hint}")
        }
    })?;
    de.end().map_err(|e| anyhow::anyhow!("{e}: expected one JSON value"))?;
    Ok(v)
}

/// What a JSON syntax error most likely means, for the message: a file cut short, NaN or
/// Infinity (which JSON has no spelling for), a number beyond f64.
pub fn syntax_hint(text: &str, e: &serde_json::Error) -> &'static str {
    if e.classify() == serde_json::error::Category::Eof {
        return " (the file ends early: cut short?)";
    }
    if e.to_string().starts_with("number out of range") {
        return " (a number too large for a 64-bit float)";
    }
    let line = text.lines().nth(e.line().saturating_sub(1)).unwrap_or("");
    let at: String = line.chars().skip(e.column().saturating_sub(2)).take(10).collect();
    if at.contains("NaN") || at.contains("Infinity") || at.contains("nan") || at.contains("inf") {
        return " (NaN and Infinity are not JSON numbers)";
    }
    ""
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Deserialize, Debug)]
    #[allow(dead_code)]
    struct P {
        ok: bool,
        pose: Option<Q>,
    }
    #[derive(serde::Deserialize, Debug)]
    #[allow(dead_code)]
    struct Q {
        q: [f64; 4],
    }

    #[test]
    fn errors_name_the_field() {
        let e = from_json::<P>(r#"{"ok": "yes"}"#).unwrap_err().to_string();
        assert!(e.contains("field `ok`"), "{e}");
        let e = from_json::<P>(r#"{"ok": true, "pose": {"q": [1, 2, 3]}}"#).unwrap_err().to_string();
        assert!(e.contains("field `pose.q`"), "{e}");
        assert!(from_json::<P>(r#"{"ok": true} {"ok": false}"#).is_err());
        assert!(from_json::<P>(r#"{"ok": true}"#).unwrap().ok);
    }
}
