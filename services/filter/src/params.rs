//! Where the filter's [`Params`] come from: the defaults, a scenario's
//! `[filter]` table, a `--params` TOML file and `--aggregate`, in that order
//! (each later source overrides the parameters it names).
//!
//! Errors name the file and the parameter, because a bad parameter is a
//! configuration mistake the user fixes in that file (exit status 2).

use std::path::Path;

use sepf::{Aggregate, Params};
use serde_json::{Map, Value};

/// A parameter source that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}: {message}")]
pub struct ParamsError {
    /// The file at fault (or `--aggregate` for the flag).
    pub file: String,
    /// The parameter the problem is about, when there is one.
    pub param: Option<String>,
    /// What is wrong, naming the parameter.
    pub message: String,
}

/// `params` as a JSON object (`None` options as `null`), the form the
/// overlays work on.
fn to_json(params: &Params) -> Map<String, Value> {
    match serde_json::to_value(params) {
        Ok(Value::Object(map)) => map,
        // Params is a plain struct of numbers: it always serialises to an
        // object.
        _ => Map::new(),
    }
}

/// Reads a TOML parameter file (names as in docs/specification.md, e.g. `n = 4.0`,
/// `aggregate = "axial"`, all optional) and lays it over `base`.
///
/// Each key is checked on its own first, so an unknown name or a value of
/// the wrong type is reported with the parameter's name; the merged set is
/// then validated ([`Params::validate`]).
pub fn overlay_params_file(base: &Params, path: &Path) -> Result<Params, ParamsError> {
    let file = path.display().to_string();
    let fail = |param: Option<String>, message: String| ParamsError {
        file: file.clone(),
        param,
        message,
    };
    let text =
        std::fs::read_to_string(path).map_err(|e| fail(None, format!("cannot be read: {e}")))?;
    let table: toml::Table = toml::from_str(&text)
        .map_err(|e| fail(None, e.to_string().trim_end().replace('\n', " ")))?;
    let overrides = match serde_json::to_value(&table) {
        Ok(Value::Object(map)) => map,
        _ => return Err(fail(None, "is not a TOML table of parameters".into())),
    };
    let mut merged = to_json(base);
    for (key, value) in overrides {
        // One key alone against the defaults: serde names unknown fields,
        // but not the field of a type error, so attribute errors here.
        let single = Value::Object(Map::from_iter([(key.clone(), value.clone())]));
        if let Err(e) = serde_json::from_value::<Params>(single) {
            return Err(fail(Some(key.clone()), format!("parameter `{key}`: {e}")));
        }
        merged.insert(key, value);
    }
    let params: Params =
        serde_json::from_value(Value::Object(merged)).map_err(|e| fail(None, e.to_string()))?;
    params
        .validate()
        .map_err(|e| fail(Some(e.param.to_string()), e.to_string()))?;
    Ok(params)
}

/// Resolves the filter's parameters: `scenario_filter` (a scenario's
/// `[filter]`, already validated by the scenario loader) or the defaults,
/// then the `--params` file over it, then `--aggregate`.
pub fn resolve_params(
    scenario_filter: Option<&Params>,
    params_file: Option<&Path>,
    aggregate: Option<Aggregate>,
) -> Result<Params, ParamsError> {
    let mut params = scenario_filter.copied().unwrap_or_default();
    if let Some(path) = params_file {
        params = overlay_params_file(&params, path)?;
    }
    if let Some(rule) = aggregate {
        params.aggregate = rule;
    }
    params.validate().map_err(|e| ParamsError {
        file: "parameters".into(),
        param: Some(e.param.to_string()),
        message: e.to_string(),
    })?;
    Ok(params)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(text: &str) -> tempfile::NamedTempFile {
        use std::io::Write;
        let mut f = tempfile::NamedTempFile::new().unwrap();
        f.write_all(text.as_bytes()).unwrap();
        f
    }

    #[test]
    fn file_overrides_only_what_it_names() {
        let base = Params {
            n: 6.0,
            r_s: 8.0,
            ..Params::default()
        };
        let f = write("r_s = 9.0\naggregate = \"extremal\"\n");
        let p = overlay_params_file(&base, f.path()).unwrap();
        assert_eq!(p.r_s, 9.0);
        assert_eq!(p.n, 6.0, "kept from the base");
        assert_eq!(p.aggregate, Aggregate::Extremal);
    }

    #[test]
    fn errors_name_file_and_parameter() {
        let cases = [
            ("n = 1.5\n", "n", "must be >= 2"),
            ("nn = 3.0\n", "nn", "unknown field"),
            ("r_u = \"big\"\n", "r_u", "invalid type"),
            ("aggregate = \"median\"\n", "aggregate", "median"),
            ("b_i = 9.0\n", "b_i", "must be < b_o"),
        ];
        for (text, param, rule) in cases {
            let f = write(text);
            let e = overlay_params_file(&Params::default(), f.path()).unwrap_err();
            let msg = e.to_string();
            assert_eq!(e.param.as_deref(), Some(param), "{msg}");
            assert!(msg.contains(&f.path().display().to_string()), "{msg}");
            assert!(msg.contains(&format!("`{param}`")), "{msg}");
            assert!(msg.contains(rule), "{msg}");
        }
    }

    #[test]
    fn unreadable_and_malformed_files_are_named() {
        let e =
            overlay_params_file(&Params::default(), Path::new("/nonexistent/p.toml")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/p.toml"), "{e}");
        let f = write("n = = 3\n");
        let e = overlay_params_file(&Params::default(), f.path()).unwrap_err();
        assert!(
            e.to_string().contains(&f.path().display().to_string()),
            "{e}"
        );
        assert_eq!(e.param, None);
    }

    #[test]
    fn aggregate_flag_wins_last() {
        let f = write("aggregate = \"sum\"\n");
        let p = resolve_params(None, Some(f.path()), Some(Aggregate::Mean)).unwrap();
        assert_eq!(p.aggregate, Aggregate::Mean);
        let p = resolve_params(None, None, None).unwrap();
        assert_eq!(p, Params::default());
    }
}
