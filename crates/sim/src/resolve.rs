//! How services and the CLI name a scenario on the command line: a path to a
//! TOML file, or `builtin:NAME` for a file of the embedded suite (NAME is its
//! file name without `.toml`, e.g. `builtin:corridor_end`).

use crate::scenario::{builtin_suite, Scenario, ScenarioError};
use std::path::Path;

/// The prefix that selects the embedded suite.
pub const BUILTIN_PREFIX: &str = "builtin:";

/// Loads the scenario named by `arg` (`builtin:NAME` or a file path).
pub fn load_scenario_arg(arg: &str) -> Result<Scenario, ScenarioError> {
    match arg.strip_prefix(BUILTIN_PREFIX) {
        Some(name) => {
            let file = format!("{name}.toml");
            match builtin_suite().into_iter().find(|(f, _)| *f == file) {
                Some((f, text)) => {
                    Scenario::from_toml_str(text, &format!("scenarios/{f}"), Path::new("."))
                }
                None => Err(ScenarioError {
                    file: arg.to_string(),
                    field: String::new(),
                    rule: format!(
                        "no built-in scenario `{name}` (have: {})",
                        builtin_names().join(", ")
                    ),
                }),
            }
        }
        None => Scenario::load(Path::new(arg)),
    }
}

/// Names of the embedded scenarios (file names without `.toml`).
pub fn builtin_names() -> Vec<&'static str> {
    builtin_suite()
        .into_iter()
        .map(|(f, _)| f.trim_end_matches(".toml"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_and_unknown_names() {
        let s = load_scenario_arg("builtin:head_on").unwrap();
        assert!(!s.name.is_empty());
        let e = load_scenario_arg("builtin:nope").unwrap_err();
        assert!(e.to_string().contains("head_on"), "{e}");
        let e = load_scenario_arg("/nonexistent/x.toml").unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x.toml"), "{e}");
    }
}
