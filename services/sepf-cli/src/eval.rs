//! `sepf eval`: one filter step, JSON in, JSON out (docs/architecture.md,
//! "JSON and CSV shapes"). The logic lives here, away from `main`, so it is testable.

use sepf::{EvalPath, Filter, Params, StepOutput, Vec3};
use serde::Deserialize;
use serde_json::{Map, Value};
use std::fmt;

/// The request read from stdin.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Request {
    /// Obstacle points, body FLU, m. `null` coordinates are NaN (JSON has no
    /// NaN): such points are skipped and counted like any non-finite point.
    #[serde(default)]
    points: Vec<[Option<f32>; 3]>,
    /// Current velocity, body FLU, m/s.
    v: [f32; 3],
    /// Operator command, body FLU, m/s.
    v_in: [f32; 3],
    /// Parameter overrides, names as in docs/specification.md.
    #[serde(default)]
    params: Option<Map<String, Value>>,
}

/// Why `sepf eval` refused its input. Each names where the problem is.
#[derive(Debug)]
pub enum EvalError {
    /// The request is not valid JSON or not of the documented shape.
    Request(String),
    /// The `--params` file could not be read or parsed.
    ParamsFile { file: String, message: String },
    /// A parameter name or value is not accepted.
    Params { source: String, message: String },
}

impl fmt::Display for EvalError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EvalError::Request(m) => write!(f, "request (stdin): {m}"),
            EvalError::ParamsFile { file, message } => write!(f, "{file}: {message}"),
            EvalError::Params { source, message } => write!(f, "{source}: {message}"),
        }
    }
}

impl std::error::Error for EvalError {}

/// Parameters from an optional TOML file, as a JSON object to merge into.
pub fn params_file(path: &str) -> Result<Map<String, Value>, EvalError> {
    let text = std::fs::read_to_string(path).map_err(|e| EvalError::ParamsFile {
        file: path.to_string(),
        message: format!("cannot read: {e}"),
    })?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| EvalError::ParamsFile {
        file: path.to_string(),
        message: e.to_string().trim_end().to_string(),
    })?;
    // Check names and types against Params right away, naming the file.
    to_params(Map::new(), &table_to_json(&table), path)?;
    Ok(table_to_json(&table))
}

fn table_to_json(t: &toml::Table) -> Map<String, Value> {
    serde_json::to_value(t)
        .ok()
        .and_then(|v| v.as_object().cloned())
        .unwrap_or_default()
}

/// Defaults, overlaid by `base` then by `overrides`, validated.
fn to_params(
    mut base: Map<String, Value>,
    overrides: &Map<String, Value>,
    source: &str,
) -> Result<Params, EvalError> {
    for (k, v) in overrides {
        base.insert(k.clone(), v.clone());
    }
    let params: Params =
        serde_json::from_value(Value::Object(base)).map_err(|e| EvalError::Params {
            source: source.to_string(),
            message: e.to_string(),
        })?;
    params.validate().map_err(|e| EvalError::Params {
        source: source.to_string(),
        message: e.to_string(),
    })?;
    Ok(params)
}

/// Runs one step for a JSON request, with `file_params` (from `--params`)
/// under the request's own `params`.
pub fn eval(
    request: &str,
    file_params: Option<&Map<String, Value>>,
    path: EvalPath,
) -> Result<StepOutput, EvalError> {
    let req: Request =
        serde_json::from_str(request).map_err(|e| EvalError::Request(e.to_string()))?;
    let base = file_params.cloned().unwrap_or_default();
    let params = to_params(base, &req.params.unwrap_or_default(), "request params")?;
    let filter = Filter::new(params).map_err(|e| EvalError::Params {
        source: "request params".into(),
        message: e.to_string(),
    })?;
    let nan = f32::NAN;
    let points: Vec<Vec3> = req
        .points
        .iter()
        .map(|p| {
            Vec3::new(
                p[0].unwrap_or(nan),
                p[1].unwrap_or(nan),
                p[2].unwrap_or(nan),
            )
        })
        .collect();
    Ok(filter.step_with(path, &points, Vec3::from(req.v), Vec3::from(req.v_in)))
}

/// The response: `{"v_ca", "v_ref", "v_in", "diagnostics"}`.
pub fn response_json(out: &StepOutput) -> String {
    serde_json::to_string(out).expect("StepOutput serialises")
}
