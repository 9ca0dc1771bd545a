//! How services and the CLI name a scenario on the command line: a path to a
//! TOML file, or `builtin:NAME` for a file of the embedded suite (NAME is its
//! file name without `.toml`, e.g. `builtin:corridor_end`). The text is
//! found by `sepf-scenarios` (which the flight services use alone); here it
//! is parsed into the whole scenario.

use crate::scenario::{Scenario, ScenarioError};

pub use sepf_scenarios::{builtin_names, BUILTIN_PREFIX};

/// Loads the scenario named by `arg` (`builtin:NAME` or a file path).
pub fn load_scenario_arg(arg: &str) -> Result<Scenario, ScenarioError> {
    let s = sepf_scenarios::read_scenario_arg(arg)?;
    Scenario::from_toml_str(&s.text, &s.file, &s.base_dir)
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
