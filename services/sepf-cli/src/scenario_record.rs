//! `sepf scenario run --record DIR`: each lockstep run written as the
//! recorder writes a flight (the same MCAP: contract channels and Foxglove
//! channels), on the simulated clock, with the scenario's world as a scene
//! (`/sepf/world`), so a failed scenario is looked at in the same viewer as
//! a real flight.

use std::path::{Path, PathBuf};

use sepf_foxglove::FoxgloveChannel;
use sepf_msgs::{CloudHeader, OperatorCommand, VelocityReference};
use sepf_recorder::channels::{header_bytes, payload_bytes};
use sepf_recorder::writer::{FoxgloveOutput, Recording, Times, WriteFailure, WriterOptions};
use sepf_sim::{lockstep::SIM_CLOCK_START_NS, RunObserver, Scenario};

/// Writes one run into an MCAP file as it is simulated.
pub struct ScenarioRecorder {
    recording: Recording,
    /// The first write error: the run goes on, the file is reported bad.
    error: Option<WriteFailure>,
    cloud: Vec<u8>,
}

impl ScenarioRecorder {
    /// Creates `path` (replacing a file there: a re-run's recording is the
    /// run's), with the scenario and its effective parameters as metadata
    /// and attachment, and its world as a scene.
    pub fn create(path: &Path, scenario: &Scenario, params: &sepf::Params) -> Result<Self, String> {
        let file = std::fs::File::create(path)
            .map_err(|e| format!("{}: cannot be created: {e}", path.display()))?;
        let params_text = toml::to_string(params).map_err(|e| e.to_string())?;
        let mut meta = std::collections::BTreeMap::new();
        meta.insert(
            "source".to_owned(),
            "sepf scenario run (lockstep)".to_owned(),
        );
        meta.insert("scenario".to_owned(), scenario.name.clone());
        meta.insert("scenario.file".to_owned(), scenario.file.clone());
        meta.insert("filter.params".to_owned(), "filter-params.toml".to_owned());
        meta.insert(
            "clock".to_owned(),
            format!("simulated: {SIM_CLOCK_START_NS} ns at t = 0, log_time = publish_time = the sample's stamp"),
        );
        let options = WriterOptions {
            queue_len: 1,
            cloud_buffers: 1,
            chunk_period: std::time::Duration::from_secs(1),
            metadata: vec![(sepf_recorder::RECORDING_METADATA.to_owned(), meta)],
            attachments: vec![(
                "filter-params.toml".to_owned(),
                "text/plain".to_owned(),
                params_text.into_bytes(),
            )],
            foxglove: FoxgloveOutput {
                in_file: true,
                view: None,
                surfaces: None,
            },
        };
        let mut recording =
            Recording::new(Some((file, path.to_owned())), &options).map_err(|e| e.to_string())?;
        let world = sepf_foxglove::world_scene(&scenario.world.triangles(), SIM_CLOCK_START_NS);
        recording
            .write_foxglove(FoxgloveChannel::World, times(0, SIM_CLOCK_START_NS), &world)
            .map_err(|e| e.to_string())?;
        Ok(Self {
            recording,
            error: None,
            cloud: Vec::new(),
        })
    }

    fn write(&mut self, topic: usize, seq: u64, stamp_ns: u64, bytes: &[u8]) {
        if self.error.is_none() {
            self.error = self
                .recording
                .write(topic, times(seq, stamp_ns), bytes)
                .err();
        }
    }

    /// Finishes the file; the first write error, if any.
    pub fn finish(self) -> Result<(), String> {
        if let Some(e) = self.error {
            return Err(e.to_string());
        }
        self.recording
            .finish()
            .map(|_| ())
            .map_err(|e| e.to_string())
    }
}

fn times(seq: u64, stamp_ns: u64) -> Times {
    Times {
        sequence: seq as u32,
        log_time: stamp_ns,
        publish_time: stamp_ns,
    }
}

impl RunObserver for ScenarioRecorder {
    fn cloud(&mut self, header: &CloudHeader, points: &[glam::Vec3]) {
        let mut cloud = std::mem::take(&mut self.cloud);
        cloud.clear();
        cloud.extend_from_slice(header_bytes(header));
        for p in points {
            for c in p.to_array() {
                cloud.extend_from_slice(&c.to_le_bytes());
            }
        }
        self.write(0, header.seq, header.stamp_taken_ns, &cloud);
        self.cloud = cloud;
    }

    fn command(&mut self, c: &OperatorCommand) {
        self.write(1, c.seq, c.stamp_taken_ns, payload_bytes(c));
    }

    fn state(&mut self, s: &sepf_msgs::VehicleState) {
        self.write(2, s.seq, s.stamp_taken_ns, payload_bytes(s));
    }

    fn reference(&mut self, r: &VelocityReference) {
        self.write(3, r.seq, r.stamp_taken_ns, payload_bytes(r));
    }
}

/// One file name per scenario, from its file (`plot::file_stem`), unique
/// within the run (`NAME-2`, ... for repeats).
pub fn unique_stems(scenarios: &[Scenario]) -> Vec<String> {
    let mut names = std::collections::HashSet::new();
    scenarios
        .iter()
        .map(|s| {
            let mut stem = crate::plot::file_stem(s);
            let mut i = 2;
            while !names.insert(stem.clone()) {
                stem = format!("{}-{i}", crate::plot::file_stem(s));
                i += 1;
            }
            stem
        })
        .collect()
}

/// `DIR/STEM.mcap`.
pub fn record_path(dir: &Path, stem: &str) -> PathBuf {
    dir.join(format!("{stem}.mcap"))
}
