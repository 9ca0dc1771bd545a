//! The `sepf-filter` service: the SEPF filter between the sensor, the
//! operator and the vehicle.
//!
//! Inputs `sensor/points` (latest wins), `operator/command`, `vehicle/state`;
//! output `filter/reference`. The math is `sepf::Filter` and the fail-safe
//! rules (docs/specification.md, "Fail-safe rules") are
//! `sepf_failsafe::filter` (shared with the lockstep simulator);
//! this crate adds the parameter sources ([`params`]), the command line
//! ([`config`]), the iceoryx2 loop ([`service`]) and the stats file
//! ([`stats`]).
//!
//! Decisions documented here (the contract leaves them to the filter):
//! - Freshness is by stamp: an input is fresh while
//!   `now - min(stamp_taken_ns, received_ns) <= timeout`. A sample already
//!   older than its timeout on arrival counts in `stale_stamps` and is stale
//!   at once; one stamped more than 50 ms ahead of its arrival counts in
//!   `future_stamps`, is used, and ages from its arrival.
//! - `--scenario` and `--params` combine: defaults < scenario `[filter]` <
//!   `--params` file (per parameter) < `--aggregate`. Only the scenario's
//!   `[filter]` table is read (`sepf-scenarios`, no simulator linked); its
//!   other tables are checked by the services that use them.
//! - A braking reference (every status but `Ok` and `NoCommand`) has
//!   `v_ref = 0` and `yaw_rate = 0`; its diagnostics and `v_in` still show
//!   what the step saw and what the pilot asked for.
//! - `cloud_seq`, `command_seq`, `state_seq` name the newest sample of each
//!   input the filter has (fresh or not; the status says which is stale).
//! - An empty cloud is valid ("nothing in range", counted in
//!   `empty_clouds`); a cloud in an unknown `frame` is refused
//!   (`InvalidInput`, counted in `unknown_frame`).
//! - The process id defaults to `filter`.

pub mod config;
pub mod params;
pub mod producers;
pub mod service;
pub mod stats;

pub use config::{Args, ConfigError, FilterConfig};
pub use sepf_node::service::Report;
pub use service::{run, FilterLoop, FilterPorts, ServiceError};

/// What `main` does with parsed arguments: resolve, run, exit status. Also
/// the entry of `sepf __service sepf-filter` (the multi-call binary).
pub fn main_with(args: Args) -> i32 {
    sepf_node::service::run_main(
        "sepf-filter: ",
        args.resolve(),
        |config| run(&config),
        |report| {
            report
                .exit
                .map_or(sepf_node::exit_code::OK, |exit| exit.exit_code())
        },
    )
}

#[cfg(test)]
mod flight_dependencies {
    //! The flight filter links no simulator (issue 13: `sepf-sim` pulls in
    //! parry3d and the whole world model). Walked from the lock file and
    //! the workspace's own manifests, normal dependencies only, so it fails
    //! when someone adds the simulator (or parry) to the filter's graph.

    use std::collections::{BTreeMap, BTreeSet};
    use std::path::Path;

    fn read_toml(path: &Path) -> toml::Table {
        let text =
            std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        text.parse()
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    }

    /// Every package the `sepf-filter` package's normal dependencies reach.
    fn filter_closure() -> BTreeSet<String> {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let workspace = read_toml(&root.join("Cargo.toml"));
        let members: BTreeMap<String, String> = workspace["workspace"]["dependencies"]
            .as_table()
            .unwrap()
            .iter()
            .filter_map(|(name, spec)| {
                let path = spec.get("path")?.as_str()?;
                Some((name.clone(), path.to_owned()))
            })
            .chain([("sepf-filter".to_owned(), "services/filter".to_owned())])
            .collect();
        // Registry packages: what the lock file says each depends on (an
        // over-approximation: every feature used anywhere in the workspace).
        let lock = read_toml(&root.join("Cargo.lock"));
        let mut registry: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for p in lock["package"].as_array().unwrap() {
            let name = p["name"].as_str().unwrap().to_owned();
            let deps = p.get("dependencies").and_then(|d| d.as_array());
            let entry = registry.entry(name).or_default();
            for d in deps.into_iter().flatten() {
                let d = d.as_str().unwrap();
                entry.insert(d.split(' ').next().unwrap().to_owned());
            }
        }
        let mut seen = BTreeSet::new();
        let mut todo = vec!["sepf-filter".to_owned()];
        while let Some(name) = todo.pop() {
            if !seen.insert(name.clone()) {
                continue;
            }
            let next: Vec<String> = match members.get(&name) {
                // A workspace package: its manifest's [dependencies], not
                // its dev-dependencies.
                Some(path) => read_toml(&root.join(path).join("Cargo.toml"))
                    .get("dependencies")
                    .and_then(|d| d.as_table())
                    .map(|d| {
                        d.iter()
                            .map(|(key, spec)| {
                                spec.get("package")
                                    .and_then(|p| p.as_str())
                                    .unwrap_or(key)
                                    .to_owned()
                            })
                            .collect()
                    })
                    .unwrap_or_default(),
                None => registry
                    .get(&name)
                    .map(|d| d.iter().cloned().collect())
                    .unwrap_or_default(),
            };
            todo.extend(next);
        }
        seen
    }

    #[test]
    fn the_flight_filter_links_no_simulator() {
        let closure = filter_closure();
        // The walk reaches what the filter is made of...
        for needed in [
            "sepf",
            "sepf-failsafe",
            "sepf-node",
            "iceoryx2",
            "glam",
            "rayon",
        ] {
            assert!(
                closure.contains(needed),
                "{needed} not reached: {closure:?}"
            );
        }
        // ...and not the simulator nor its geometry.
        let sim: Vec<&String> = closure
            .iter()
            .filter(|n| *n == "sepf-sim" || n.starts_with("parry"))
            .collect();
        assert!(sim.is_empty(), "the flight filter links {sim:?}");
    }
}
