//! What `sepf up --record FILE --view [ADDR]` adds to a stack: one
//! `sepf-recorder` process that writes the MCAP file, serves the live view,
//! or both.
//!
//! One process for both, not two: each subscriber of `vehicle/state` takes
//! one of the topic's four ports (sensor, filter, supervisor monitor,
//! recorder fill them in the demo), so a separate viewer would not get one.
//!
//! The recorder is told what the stack's filter runs with, so the file can
//! be re-run (`sepf flight replay`) and the view draws the filter's own SEPF
//! surfaces: the filter's `--scenario` and `--aggregate` as metadata, and
//! its effective parameters (defaults < scenario < `--params` <
//! `--aggregate`) as a full parameter file, attached.

use std::path::{Path, PathBuf};

use clap::Parser;
use sepf_stack::{ProcessSpec, Stack};

/// Where `--view` listens when given without an address: Foxglove's
/// default connection, this machine only.
pub const DEFAULT_VIEW: &str = "127.0.0.1:8765";

/// The recorder's process id when `sepf up` adds one.
pub const RECORDER_ID: &str = "recorder";

/// What `--record` and `--view` ask for.
#[derive(Debug, Clone, Default)]
pub struct RecordRequest {
    /// The MCAP file.
    pub record: Option<PathBuf>,
    /// HOST:PORT of the live view.
    pub view: Option<String>,
}

/// Adds the recorder (or changes the stack's own) so it records into
/// `request.record` and serves `request.view`. `scratch` receives the
/// filter's effective parameter file. Errors say what is wrong with the
/// stack's filter arguments.
pub fn add_recorder(
    stack: &mut Stack,
    request: &RecordRequest,
    scratch: &Path,
) -> Result<(), String> {
    if request.record.is_none() && request.view.is_none() {
        return Ok(());
    }
    let mut args = Vec::new();
    if let Some(file) = &request.record {
        args.extend(["--output".to_owned(), absolute(file).display().to_string()]);
    }
    if let Some(view) = &request.view {
        args.extend(["--view".to_owned(), view.clone()]);
    }
    args.extend(filter_meta(stack, scratch)?);

    if let Some(existing) = stack.processes.iter_mut().find(|p| is_recorder(&p.bin)) {
        // The stack records already: `--record` names the file instead of
        // the stack's, `--view` is added.
        if request.record.is_some() {
            remove_flag(&mut existing.args, "--output");
        }
        existing.args.extend(args);
        return Ok(());
    }
    let template = stack
        .processes
        .iter()
        .find(|p| is_filter(&p.bin))
        .or(stack.processes.first())
        .ok_or("the stack has no process")?;
    let recorder = ProcessSpec {
        id: unique_id(stack),
        bin: "sepf-recorder".to_owned(),
        args,
        env: Default::default(),
        cwd: stack.base_dir.clone(),
        // Losing the recording must never stop the flight.
        critical: false,
        // First, so it records the others' start.
        after: Vec::new(),
        heartbeat: true,
        tty: false,
        restart: template.restart,
        health: template.health,
        sched: None,
        cpus: Vec::new(),
    };
    stack.processes.insert(0, recorder);
    Ok(())
}

fn is_recorder(bin: &str) -> bool {
    Path::new(bin)
        .file_name()
        .is_some_and(|n| n == "sepf-recorder")
}

fn is_filter(bin: &str) -> bool {
    Path::new(bin)
        .file_name()
        .is_some_and(|n| n == "sepf-filter")
}

fn unique_id(stack: &Stack) -> String {
    let taken = |id: &str| stack.processes.iter().any(|p| p.id == id);
    if !taken(RECORDER_ID) {
        return RECORDER_ID.to_owned();
    }
    (2..)
        .map(|n| format!("{RECORDER_ID}-{n}"))
        .find(|id| !taken(id))
        .unwrap_or_default()
}

fn absolute(path: &Path) -> PathBuf {
    if path.is_absolute() {
        return path.to_owned();
    }
    std::env::current_dir()
        .map(|cwd| cwd.join(path))
        .unwrap_or_else(|_| path.to_owned())
}

/// `flag VALUE` and `flag=VALUE` taken out of `args`.
fn remove_flag(args: &mut Vec<String>, flag: &str) {
    let mut i = 0;
    while i < args.len() {
        if args[i] == flag {
            args.drain(i..(i + 2).min(args.len()));
        } else if args[i].starts_with(&format!("{flag}=")) {
            args.remove(i);
        } else {
            i += 1;
        }
    }
}

/// The recorder arguments that describe the stack's filter: `--meta
/// filter.scenario=...`, `filter.aggregate`, and its effective parameters
/// written to `scratch` and passed as `--sepf-params` (attached, and named
/// by `filter.params` so a replay uses them). Nothing without a filter.
fn filter_meta(stack: &Stack, scratch: &Path) -> Result<Vec<String>, String> {
    let Some(filter) = stack.processes.iter().find(|p| is_filter(&p.bin)) else {
        return Ok(Vec::new());
    };
    let argv = std::iter::once("sepf-filter".to_owned())
        .chain(["--domain".to_owned(), stack.domain.clone()])
        .chain(filter.args.iter().cloned());
    let mut parsed = sepf_filter_service::Args::try_parse_from(argv)
        .map_err(|e| format!("process {:?}: its arguments: {e}", filter.id))?;
    // The filter resolves relative paths against its own working directory.
    if let Some(p) = parsed.params.as_mut().filter(|p| p.is_relative()) {
        *p = filter.cwd.join(&*p);
    }
    if let Some(s) = parsed
        .scenario
        .as_mut()
        .filter(|s| !s.starts_with("builtin:") && Path::new(s.as_str()).is_relative())
    {
        *s = filter.cwd.join(&*s).display().to_string();
    }
    let config = parsed
        .resolve()
        .map_err(|e| format!("process {:?}: {e}", filter.id))?;
    let params_file = scratch.join("filter-params.toml");
    let text = toml::to_string(&config.params).map_err(|e| e.to_string())?;
    std::fs::create_dir_all(scratch)
        .and_then(|()| std::fs::write(&params_file, text))
        .map_err(|e| format!("{}: {e}", params_file.display()))?;
    let mut args = vec![
        "--sepf-params".to_owned(),
        params_file.display().to_string(),
        "--meta".to_owned(),
        format!("filter.params={}", params_file.display()),
    ];
    if let Some(s) = &parsed.scenario {
        args.extend(["--meta".to_owned(), format!("filter.scenario={s}")]);
    }
    if let Some(a) = parsed.aggregate {
        args.extend([
            "--meta".to_owned(),
            format!("filter.aggregate={}", a.name()),
        ]);
    }
    Ok(args)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demo() -> Stack {
        crate::up::load(None).unwrap()
    }

    #[test]
    fn record_adds_one_recorder_first_with_the_filters_parameters() {
        let dir = tempfile::tempdir().unwrap();
        let mut stack = demo();
        let before = stack.processes.len();
        let request = RecordRequest {
            record: Some(dir.path().join("f.mcap")),
            view: Some(DEFAULT_VIEW.to_owned()),
        };
        add_recorder(&mut stack, &request, dir.path()).unwrap();
        assert_eq!(stack.processes.len(), before + 1);
        let r = &stack.processes[0];
        assert_eq!(
            (r.id.as_str(), r.bin.as_str()),
            (RECORDER_ID, "sepf-recorder")
        );
        assert!(!r.critical);
        let args = r.args.join(" ");
        assert!(args.contains(&format!("--output {}", dir.path().join("f.mcap").display())));
        assert!(args.contains("--view 127.0.0.1:8765"));
        assert!(args.contains("filter.scenario=builtin:demo_room"), "{args}");
        // The parameter file is the filter's effective set, whole.
        let text = std::fs::read_to_string(dir.path().join("filter-params.toml")).unwrap();
        let params: sepf::Params = toml::from_str(&text).unwrap();
        let scenario = sepf_scenarios::read_scenario_arg("builtin:demo_room")
            .unwrap()
            .filter_params()
            .unwrap();
        assert_eq!(params, scenario);
        // The stack stays valid for the supervisor: ids unique.
        let mut ids: Vec<_> = stack.processes.iter().map(|p| &p.id).collect();
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), stack.processes.len());
    }

    #[test]
    fn a_stack_that_records_already_gets_the_new_file_not_a_second_recorder() {
        let dir = tempfile::tempdir().unwrap();
        let mut stack = sepf_stack::load_stack(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/stacks/demo-recorded.toml"),
        )
        .unwrap();
        let before = stack.processes.len();
        let file = dir.path().join("mine.mcap");
        let request = RecordRequest {
            record: Some(file.clone()),
            view: None,
        };
        add_recorder(&mut stack, &request, dir.path()).unwrap();
        assert_eq!(stack.processes.len(), before);
        let r = stack
            .processes
            .iter()
            .find(|p| p.bin == "sepf-recorder")
            .unwrap();
        let outputs: Vec<_> = r
            .args
            .windows(2)
            .filter(|w| w[0] == "--output")
            .map(|w| w[1].clone())
            .collect();
        assert_eq!(outputs, [file.display().to_string()]);
    }

    #[test]
    fn neither_flag_changes_nothing_and_flags_come_out_whole() {
        let mut stack = demo();
        let before = stack.clone();
        add_recorder(
            &mut stack,
            &RecordRequest::default(),
            Path::new("/nonexistent"),
        )
        .unwrap();
        assert_eq!(stack, before);
        let mut args: Vec<String> = ["--a", "--output", "x", "--output=y", "--b"]
            .map(String::from)
            .to_vec();
        remove_flag(&mut args, "--output");
        assert_eq!(args, ["--a", "--b"]);
    }
}
