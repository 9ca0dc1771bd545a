//! The Monte Carlo generator: deterministic per seed, never spawns the
//! vehicle in or near an obstacle, scripts that really aim at obstacles,
//! and every kind of feature and segment shows up.

use std::collections::BTreeSet;

use sepf::Params;
use sepf_sim::montecarlo::{
    episode, generate, ray_hits_obstacle, Intent, MonteCarloConfig, MAX_COMMAND_ELEVATION_DEG,
};
use std::path::Path;

use sepf_sim::montecarlo::{WorldKind, SENSOR_SETS};
use sepf_sim::scenario::ModelKind;
use sepf_sim::terrain::GroundKind;
use sepf_sim::{VehicleModel, World};

const SEEDS: u64 = 300;

#[test]
fn same_seed_same_episode_other_seed_other_episode() {
    let cfg = MonteCarloConfig::default();
    let a = generate(&cfg, 42, 0);
    let b = generate(&cfg, 42, 0);
    assert_eq!(a.toml, b.toml);
    assert_eq!(a.scenario.obstacles, b.scenario.obstacles);
    assert_eq!(a.segments, b.segments);
    let c = generate(&cfg, 43, 0);
    assert_ne!(a.toml, c.toml);
    // Episode i of base seed S is the episode of seed S + i.
    let e = episode(&cfg, 40, 2);
    assert_eq!(e.seed, 42);
    assert_eq!(e.scenario.obstacles, a.scenario.obstacles);
    assert_eq!(e.scenario.commands, a.scenario.commands);
}

#[test]
fn vehicle_never_spawns_inside_or_near_an_obstacle() {
    let cfg = MonteCarloConfig::default();
    let p = Params::default();
    let mut worst = f32::INFINITY;
    for seed in 0..SEEDS {
        let e = generate(&cfg, seed, seed);
        let s = &e.scenario;
        assert!(!s.obstacles.is_empty(), "seed {seed}: empty world");
        // Distance from the vehicle centre to the nearest clutter surface
        // (the ground is drawn 0.8-4 m below, on purpose nearer).
        let clutter = World::from_specs(&s.obstacles, Path::new(".")).unwrap();
        let d = clutter.clearance(s.vehicle.start, 0.0);
        worst = worst.min(d);
        assert!(
            d >= p.r_u + p.d_s,
            "seed {seed}: start {:?} is {d:.3} m from an obstacle (< r_u + d_s = {})",
            s.vehicle.start,
            p.r_u + p.d_s
        );
    }
    eprintln!("closest spawn over {SEEDS} seeds: {worst:.3} m from a surface");
}

#[test]
fn scripts_aim_at_obstacles_within_the_sensor_view() {
    let cfg = MonteCarloConfig::default();
    let max_tan = MAX_COMMAND_ELEVATION_DEG.to_radians().tan() + 1e-3;
    let (mut aims, mut others) = (0usize, 0usize);
    let mut intents = BTreeSet::new();
    let mut features = BTreeSet::new();
    for seed in 0..SEEDS {
        let e = generate(&cfg, seed, seed);
        let s = &e.scenario;
        features.extend(e.features.iter().copied());
        assert_eq!(e.obstacle_feature.len(), s.obstacles.len());
        assert_eq!(e.segments.len(), s.commands.len());
        assert!(
            matches!(e.segments[0].intent, Intent::Aim { .. }),
            "seed {seed}: the first segment must aim at an obstacle: {:?}",
            e.segments[0]
        );
        for (seg, cmd) in e.segments.iter().zip(&s.commands) {
            assert_eq!(seg.from_s, cmd.from_s);
            assert_eq!(seg.v.to_array(), cmd.v);
            let v = seg.v_world;
            let h = v.truncate().length();
            assert!(
                v.z.abs() <= max_tan * h + 1e-6,
                "seed {seed}: command {v:?} outside ±{MAX_COMMAND_ELEVATION_DEG}°"
            );
            match seg.intent {
                Intent::Aim { index, point } => {
                    aims += 1;
                    intents.insert("aim");
                    assert!(
                        v.length() >= 1.99,
                        "seed {seed}: aim is not full stick: {v:?}"
                    );
                    assert!(
                        ray_hits_obstacle(&s.world, index, s.vehicle.start, v, 100.0),
                        "seed {seed}: segment at {} s aims at obstacle {index} (point {point:?}) but its ray {v:?} misses it",
                        seg.from_s
                    );
                }
                Intent::Release => {
                    others += 1;
                    intents.insert("release");
                    assert_eq!(v.length(), 0.0);
                }
                Intent::RandomHeading => {
                    others += 1;
                    intents.insert("random");
                    assert!(v.length() >= 1.99);
                }
                Intent::ClimbDive => {
                    others += 1;
                    intents.insert("climb_dive");
                    assert!(v.z.abs() > 0.2, "seed {seed}: climb/dive is level: {v:?}");
                }
            }
        }
    }
    eprintln!("{aims} aim segments, {others} others; features {features:?}");
    assert!(aims > others, "most segments aim at obstacles");
    assert_eq!(
        intents.into_iter().collect::<Vec<_>>(),
        ["aim", "climb_dive", "random", "release"]
    );
    assert_eq!(
        features.into_iter().collect::<Vec<_>>(),
        ["ball", "box", "corridor", "cylinder", "doorway"]
    );
}

#[test]
fn quadrotor_option_and_duration_are_written() {
    let cfg = MonteCarloConfig {
        model: ModelKind::Quadrotor,
        duration_s: 7.5,
        ..MonteCarloConfig::default()
    };
    let e = generate(&cfg, 5, 0);
    assert!(matches!(
        e.scenario.vehicle.model,
        VehicleModel::Quadrotor(_)
    ));
    assert_eq!(e.scenario.duration_s, 7.5);
    assert!(e.scenario.commands.iter().all(|c| c.from_s < 7.5));
}

/// The field world adds ground, sensors and noise from its own RNG stream:
/// the clutter and the script of a seed are those of the lab world, the
/// ground is 0.8-4 m below the start, and every sensor set and noise kind
/// shows up. The lab world keeps the original single `[sensor]` file.
#[test]
fn field_draws_ground_sensors_and_noise_over_the_lab_clutter() {
    let field = MonteCarloConfig::default();
    assert_eq!(field.world, WorldKind::Field);
    let lab = MonteCarloConfig {
        world: WorldKind::Lab,
        ..field
    };
    let mut sets = BTreeSet::new();
    let (mut spurious, mut legs, mut altitudes) = (0, 0, Vec::new());
    for seed in 0..SEEDS {
        let f = generate(&field, seed, seed);
        let l = generate(&lab, seed, seed);
        assert_eq!(f.scenario.obstacles, l.scenario.obstacles, "seed {seed}");
        assert_eq!(f.scenario.commands, l.scenario.commands, "seed {seed}");
        assert!(l.field.is_none() && l.scenario.terrain.is_empty());
        assert!(l.toml.contains("\n[sensor]\n") && !l.toml.contains("[ground]"));
        let draw = f.field.as_ref().unwrap();
        let g = f.scenario.terrain.ground.as_ref().unwrap();
        assert_eq!(g.kind, GroundKind::Flat);
        let alt = f.scenario.vehicle.start.z - g.height_m;
        assert!((0.8..=4.0001).contains(&alt), "seed {seed}: altitude {alt}");
        assert!((alt - draw.altitude_m).abs() < 1e-3);
        altitudes.push(alt);
        assert_eq!(f.scenario.sensors.len(), draw.sensors.len());
        assert_eq!(
            f.scenario.sensors, draw.sensors,
            "the file says what was drawn"
        );
        sets.insert(draw.sensor_set);
        spurious += usize::from(draw.spurious_per_frame > 0.0);
        legs += usize::from(draw.self_returns);
    }
    assert_eq!(sets.len(), SENSOR_SETS.len(), "{sets:?}");
    assert!(
        spurious > SEEDS as usize / 4 && legs > SEEDS as usize / 8,
        "{spurious} {legs}"
    );
    altitudes.sort_by(f32::total_cmp);
    assert!(
        altitudes[0] < 1.2 && altitudes[altitudes.len() - 1] > 3.6,
        "{altitudes:?}"
    );
}
