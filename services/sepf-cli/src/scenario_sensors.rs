//! `sepf scenario sensors FILE`: what a scenario's sensors cover, written
//! as the filter's `--sensor` declarations. A stack that runs one
//! `sepf-sensor-sim --sensor ID` per sensor gives the filter these
//! (`deploy/stacks/camera-pair.toml`), so the filter knows what each
//! covers, as the lockstep runner does from the scenario itself.

use std::process::ExitCode;

use sepf_sim::resolve::load_scenario_arg;

/// `sepf scenario sensors`.
#[derive(Debug, clap::Args)]
pub struct SensorsArgs {
    /// A scenario file or builtin:NAME.
    #[arg(value_name = "FILE")]
    pub file: String,
}

/// One line per sensor on stdout, `--sensor ID,az=..,el=..,range=..,pos=..,rpy=..`
/// (what the filter's `--sensor` reads back to the same coverage); the
/// scenario and each sensor's kind on stderr.
pub fn run(a: SensorsArgs) -> ExitCode {
    let scenario = match load_scenario_arg(&a.file) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("sepf scenario: error: {e}");
            return ExitCode::from(2);
        }
    };
    eprintln!(
        "{} ({}): {} sensor(s); run one `sepf-sensor-sim --scenario {} --sensor ID` each, \
         and give the filter:",
        a.file,
        scenario.name,
        scenario.sensors.len(),
        a.file
    );
    for line in declarations(&scenario) {
        println!("{line}");
    }
    ExitCode::SUCCESS
}

/// The filter's `--sensor` declaration of every sensor of `scenario`, in
/// sensor id order.
pub fn declarations(scenario: &sepf_sim::Scenario) -> Vec<String> {
    scenario
        .sensors
        .iter()
        .enumerate()
        .map(|(id, spec)| format!("--sensor {id},{}", spec.coverage().to_fields()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use sepf_failsafe::coverage::Coverage;

    #[test]
    fn every_sensor_is_declared_with_the_coverage_the_simulator_gives_it() {
        let s = load_scenario_arg("builtin:camera_pair_backwards").unwrap();
        let lines = declarations(&s);
        assert_eq!(lines.len(), 2);
        for (id, line) in lines.iter().enumerate() {
            let (head, fields) = line
                .strip_prefix("--sensor ")
                .and_then(|l| l.split_once(','))
                .unwrap();
            assert_eq!(head, id.to_string());
            assert_eq!(Coverage::parse_fields(fields), Ok(s.sensors[id].coverage()));
        }
        // The rear camera is the front one turned about z.
        assert!(lines[1].contains("rpy=0:15:180"), "{}", lines[1]);
    }

    /// `deploy/stacks/camera-pair.toml` runs one sensor process per sensor
    /// of its scenario and declares to the filter what this command prints.
    #[test]
    fn the_camera_pair_stack_declares_what_its_scenario_covers() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../deploy/stacks/camera-pair.toml");
        let doc: toml::Value = toml::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let args_of = |bin: &str| -> Vec<Vec<String>> {
            doc["process"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|p| p["bin"].as_str() == Some(bin))
                .map(|p| {
                    let args = p["args"].as_array().unwrap().iter();
                    args.map(|a| a.as_str().unwrap().to_string()).collect()
                })
                .collect()
        };
        let value_of = |args: &[String], flag: &str| -> Vec<String> {
            args.windows(2)
                .filter(|w| w[0] == flag)
                .map(|w| w[1].clone())
                .collect()
        };
        let filter = &args_of("sepf-filter")[0];
        let scenario = &value_of(filter, "--scenario")[0];
        let declared: Vec<String> = value_of(filter, "--sensor")
            .iter()
            .map(|d| format!("--sensor {d}"))
            .collect();
        let s = load_scenario_arg(scenario).unwrap();
        assert_eq!(declared, declarations(&s), "{}", path.display());
        let mut ids: Vec<String> = args_of("sepf-sensor-sim")
            .iter()
            .flat_map(|a| {
                assert_eq!(value_of(a, "--scenario"), [scenario.as_str()]);
                value_of(a, "--sensor")
            })
            .collect();
        ids.sort();
        assert_eq!(ids, ["0", "1"], "one sensor process per sensor");
    }
}
