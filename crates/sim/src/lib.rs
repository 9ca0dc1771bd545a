//! sepf-sim: the simulator. A world of parry3d shapes, sensor models by ray
//! casting, vehicle dynamics, ground-truth clearance, scenario files and the
//! lockstep runner. No IPC.
//!
//! ```no_run
//! use sepf_sim::{builtin_scenarios, run_scenario, RunOptions};
//! for scenario in builtin_scenarios().unwrap() {
//!     let result = run_scenario(&scenario, &RunOptions::default());
//!     println!("{}: passed = {}", result.name, result.passed);
//! }
//! ```

pub mod dynamics;
pub mod lockstep;
pub mod metrics;
pub mod montecarlo;
pub mod obj;
pub mod resolve;
pub mod scenario;
pub mod sensor;
pub mod terrain;
pub mod world;

pub use dynamics::{Command, VehicleModel, VehicleState};
pub use lockstep::{
    effective_params, run_scenario, simulate, simulate_observed, Run, RunObserver, RunOptions,
    SensorCloud,
};
pub use metrics::{Check, Metrics, Sample, ScenarioResult, Status};
pub use scenario::{builtin_scenarios, builtin_suite, Scenario, ScenarioError};
pub use sensor::{Sensor, SensorSpec};
pub use terrain::{CeilingSpec, GroundSpec, OverhangSpec, Terrain};
pub use world::{ObstacleSpec, World};
