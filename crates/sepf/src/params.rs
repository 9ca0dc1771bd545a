//! Filter parameters, their defaults and the rules they must obey
//! (docs/specification.md, "Parameters"). All lengths in metres, speeds in
//! m/s, accelerations in m/s², times in seconds.

use serde::{Deserialize, Serialize};
use std::fmt;

/// How the per-point avoidance vectors are reduced to one `v_ca`
/// (docs/specification.md, "Aggregation: from many points to `v_ca`").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Aggregate {
    /// Per-SEPF braking and lateral extremes in the SEPF's own frame, then the
    /// two SEPFs combined per axis of the command SEPF's frame. The default.
    #[default]
    Axial,
    /// The paper's literal rule: per body axis, max positive plus min negative
    /// component over the vectors of both SEPFs pooled.
    Extremal,
    /// Sum of all vectors (rejected by the paper, kept for comparison).
    Sum,
    /// Mean of the non-zero vectors (rejected by the paper, kept for comparison).
    Mean,
}

impl Aggregate {
    /// Every rule, in the order the docs list them.
    pub const ALL: [Aggregate; 4] = [
        Aggregate::Axial,
        Aggregate::Extremal,
        Aggregate::Sum,
        Aggregate::Mean,
    ];

    /// The name used in files and on command lines.
    pub fn name(self) -> &'static str {
        match self {
            Aggregate::Axial => "axial",
            Aggregate::Extremal => "extremal",
            Aggregate::Sum => "sum",
            Aggregate::Mean => "mean",
        }
    }
}

impl fmt::Display for Aggregate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Aggregate {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Aggregate::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| {
                format!(
                    "unknown aggregate rule `{s}` (expected one of: axial, extremal, sum, mean)"
                )
            })
    }
}

/// The SEPF parameters. Field names are the ones of docs/specification.md
/// and of every file format (`params` in `sepf eval`, `[filter]` in scenario files, `--params`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    /// Radius of the smallest sphere around the vehicle, m.
    pub r_u: f32,
    /// Safety distance kept between the vehicle sphere and obstacles, m.
    pub d_s: f32,
    /// Braking deceleration the vehicle can always achieve, m/s².
    pub a_max: f32,
    /// Sensor range; the outer front length while a command is given, m.
    pub r_s: f32,
    /// Tip flattening exponent (real, `>= 2`), shared by every half.
    pub n: f32,
    /// Outer width (along `e1`), m.
    pub b_o: f32,
    /// Outer height (along `e2`), m.
    pub c_o: f32,
    /// Inner width; `None` means `r_u + d_s`.
    pub b_i: Option<f32>,
    /// Inner height; `None` means `r_u + d_s`.
    pub c_i: Option<f32>,
    /// Clamp on `|v_in|` and on `|v_ref|`, m/s.
    pub v_max: f32,
    /// Smallest gap kept between inner and outer front length, m.
    pub margin: f32,
    /// Latency compensation added to the braking distance, s (0 = the paper).
    pub t_delay: f32,
    /// Aggregation rule.
    pub aggregate: Aggregate,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            r_u: 0.5,
            d_s: 0.5,
            a_max: 1.0,
            r_s: 10.0,
            n: 4.0,
            b_o: 5.0,
            c_o: 5.0,
            b_i: None,
            c_i: None,
            v_max: 2.0,
            margin: 0.25,
            t_delay: 0.0,
            aggregate: Aggregate::Axial,
        }
    }
}

/// Largest accepted tip exponent `n` (see [`Params::validate`]).
pub const MAX_N: f32 = 12.0;

/// Smallest accepted `a_max` (m/s²).
pub const MIN_SIZE: f32 = 1e-6;

/// Smallest accepted length (m): `r_u`, `b_i`, `c_i`, `margin`.
pub const MIN_LENGTH: f32 = 1e-3;

/// Largest accepted length (m): `r_s`, `b_o`, `c_o` (and so every other).
pub const MAX_LENGTH: f32 = 1e3;

/// A parameter set refused by [`Params::validate`]: which parameter, which rule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("parameter `{param}`: {rule} (got {value})")]
pub struct ParamError {
    /// The parameter the rule is about (the first one named when a rule ties two).
    pub param: &'static str,
    /// The rule, in words, e.g. "must be >= 2".
    pub rule: &'static str,
    /// The offending value, formatted.
    pub value: String,
}

impl Params {
    /// Inner width, with its default applied.
    pub fn inner_width(&self) -> f32 {
        self.b_i.unwrap_or(self.r_u + self.d_s)
    }

    /// Inner height, with its default applied.
    pub fn inner_height(&self) -> f32 {
        self.c_i.unwrap_or(self.r_u + self.d_s)
    }

    /// Checks every rule of docs/specification.md, "Parameters": the paper's,
    /// plus the few this implementation needs to stay finite (marked
    /// "extension" below). Names the first one broken.
    pub fn validate(&self) -> Result<(), ParamError> {
        let b_i = self.inner_width();
        let c_i = self.inner_height();
        self.check_finite(b_i, c_i)?;
        self.check_magnitudes(b_i, c_i)?;
        self.check_signs(b_i, c_i)?;
        self.check_nesting(b_i, c_i)
    }

    /// Every parameter, and the inner widths derived from them, is finite.
    fn check_finite(&self, b_i: f32, c_i: f32) -> Result<(), ParamError> {
        let all = [
            ("r_u", self.r_u),
            ("d_s", self.d_s),
            ("a_max", self.a_max),
            ("r_s", self.r_s),
            ("n", self.n),
            ("b_o", self.b_o),
            ("c_o", self.c_o),
            ("b_i", b_i),
            ("c_i", c_i),
            ("v_max", self.v_max),
            ("margin", self.margin),
            ("t_delay", self.t_delay),
        ];
        for (name, v) in all {
            if !v.is_finite() {
                return broken(name, "must be finite", v);
            }
        }
        Ok(())
    }

    /// The exponent and the lengths stay where f32 holds the powers.
    fn check_magnitudes(&self, b_i: f32, c_i: f32) -> Result<(), ParamError> {
        if self.n < 2.0 {
            return broken("n", "must be >= 2", self.n);
        }
        // Extension: beyond 12 the f32 powers of the fast paths lose the
        // 1e-5 agreement with the reference (fuzzing found 0.7% at n = 17.9),
        // and the shape is already within a few % of its box.
        if self.n > MAX_N {
            return broken("n", "must be <= 12", self.n);
        }
        if self.r_u <= 0.0 {
            return broken("r_u", "must be > 0", self.r_u);
        }
        if self.a_max <= 0.0 {
            return broken("a_max", "must be > 0", self.a_max);
        }
        // Extensions: lengths between 1 mm and 1 km. With n up to 12 the
        // powers (1/len)^n then stay inside f32 (1e-36..1e36); outside it,
        // subnormal sizes broke the fast paths' reciprocals (F1, F4) and a
        // 3.7e20 m outer width made the outer radius infinite and the
        // reference's ramp inf/inf (F7). Found by fuzzing.
        if self.a_max < MIN_SIZE {
            return broken("a_max", "must be >= 1e-6", self.a_max);
        }
        for (name, v) in [
            ("r_u", self.r_u),
            ("b_i", b_i),
            ("c_i", c_i),
            ("margin", self.margin),
        ] {
            if v > 0.0 && v < MIN_LENGTH {
                return broken(name, "must be >= 1e-3", v);
            }
        }
        for (name, v) in [("r_s", self.r_s), ("b_o", self.b_o), ("c_o", self.c_o)] {
            if v > MAX_LENGTH {
                return broken(name, "must be <= 1000", v);
            }
        }
        Ok(())
    }

    /// Signs (and the least speed) the formulas rely on.
    fn check_signs(&self, b_i: f32, c_i: f32) -> Result<(), ParamError> {
        // Extensions: signs the formulas rely on.
        if self.d_s < 0.0 {
            return broken("d_s", "must be >= 0", self.d_s);
        }
        if self.v_max <= 0.0 {
            return broken("v_max", "must be > 0", self.v_max);
        }
        // Extension: below the 1 mm/s at which a command counts as given
        // (`EPS_SPEED`) no command could ever be flown, and a v_max of
        // 1e-22 m/s clamped to lengths f32 cannot square (fuzzing, F5).
        if self.v_max < crate::EPS_SPEED {
            return broken("v_max", "must be >= 1e-3", self.v_max);
        }
        if self.margin <= 0.0 {
            return broken("margin", "must be > 0", self.margin);
        }
        if self.t_delay < 0.0 {
            return broken("t_delay", "must be >= 0", self.t_delay);
        }
        if b_i <= 0.0 {
            return broken("b_i", "must be > 0", b_i);
        }
        if c_i <= 0.0 {
            return broken("c_i", "must be > 0", c_i);
        }
        Ok(())
    }

    /// The shapes nest: inner inside outer, the vehicle and its margins
    /// inside the sensing range and the outer shape.
    fn check_nesting(&self, b_i: f32, c_i: f32) -> Result<(), ParamError> {
        if b_i >= self.b_o {
            return broken("b_i", "must be < b_o", b_i);
        }
        if c_i >= self.c_o {
            return broken("c_i", "must be < c_o", c_i);
        }
        if self.r_u + self.d_s + self.margin >= self.r_s {
            return broken("r_s", "must be > r_u + d_s + margin", self.r_s);
        }
        if self.b_o < 2.0 * self.r_u {
            return broken("b_o", "must be >= 2 r_u", self.b_o);
        }
        if self.c_o < 2.0 * self.r_u {
            return broken("c_o", "must be >= 2 r_u", self.c_o);
        }
        // Extension: with no command the motion SEPF's outer front length is
        // b_o, and its inner front length min(.., b_o - margin) must stay > 0.
        if self.margin >= self.b_o {
            return broken("margin", "must be < b_o", self.margin);
        }
        Ok(())
    }

    /// Braking distance at speed `speed` (m/s), with latency compensation:
    /// `d_min = |v|² / (2 a_max) + |v| t_delay`.
    pub fn braking_distance(&self, speed: f32) -> f32 {
        speed * speed / (2.0 * self.a_max) + speed * self.t_delay
    }
}

/// The error for `param` breaking `rule` with `value`.
fn broken(param: &'static str, rule: &'static str, value: f32) -> Result<(), ParamError> {
    Err(ParamError {
        param,
        rule,
        value: value.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_as_documented() {
        let p = Params::default();
        p.validate().unwrap();
        assert_eq!(p.inner_width(), 1.0);
        assert_eq!(p.inner_height(), 1.0);
        assert_eq!(p.aggregate, Aggregate::Axial);
    }

    fn refused(p: Params) -> ParamError {
        p.validate().expect_err("should be refused")
    }

    #[test]
    fn each_rule_is_refused_with_its_parameter_named() {
        let d = Params::default();
        let cases: Vec<(Params, &str, &str)> = vec![
            (Params { r_u: f32::NAN, ..d }, "r_u", "must be finite"),
            (
                Params {
                    t_delay: f32::INFINITY,
                    ..d
                },
                "t_delay",
                "must be finite",
            ),
            (
                Params {
                    b_i: Some(f32::NAN),
                    ..d
                },
                "b_i",
                "must be finite",
            ),
            (Params { n: 1.9, ..d }, "n", "must be >= 2"),
            (Params { r_u: 0.0, ..d }, "r_u", "must be > 0"),
            (Params { r_u: 5.8e-39, ..d }, "r_u", "must be >= 1e-3"),
            (Params { a_max: 1e-9, ..d }, "a_max", "must be >= 1e-6"),
            (Params { r_u: 5e-4, ..d }, "r_u", "must be >= 1e-3"),
            (Params { b_o: 3.7e20, ..d }, "b_o", "must be <= 1000"),
            (Params { c_o: 1001.0, ..d }, "c_o", "must be <= 1000"),
            (Params { r_s: 2000.0, ..d }, "r_s", "must be <= 1000"),
            (
                Params {
                    b_i: Some(5.9e-39),
                    ..d
                },
                "b_i",
                "must be >= 1e-3",
            ),
            (
                Params {
                    c_i: Some(8.7e-44),
                    ..d
                },
                "c_i",
                "must be >= 1e-3",
            ),
            (Params { n: 17.9, ..d }, "n", "must be <= 12"),
            (
                Params {
                    v_max: 1.3e-22,
                    ..d
                },
                "v_max",
                "must be >= 1e-3",
            ),
            (
                Params {
                    margin: 1.3e-22,
                    ..d
                },
                "margin",
                "must be >= 1e-3",
            ),
            (Params { a_max: 0.0, ..d }, "a_max", "must be > 0"),
            (Params { a_max: -1.0, ..d }, "a_max", "must be > 0"),
            (
                Params {
                    b_i: Some(5.0),
                    ..d
                },
                "b_i",
                "must be < b_o",
            ),
            (
                Params {
                    c_i: Some(6.0),
                    ..d
                },
                "c_i",
                "must be < c_o",
            ),
            (
                Params { r_s: 1.25, ..d },
                "r_s",
                "must be > r_u + d_s + margin",
            ),
            (
                Params {
                    b_o: 0.9,
                    b_i: Some(0.5),
                    ..d
                },
                "b_o",
                "must be >= 2 r_u",
            ),
            (
                Params {
                    c_o: 0.9,
                    c_i: Some(0.5),
                    ..d
                },
                "c_o",
                "must be >= 2 r_u",
            ),
            (Params { margin: 0.0, ..d }, "margin", "must be > 0"),
            (Params { d_s: -0.1, ..d }, "d_s", "must be >= 0"),
            (Params { v_max: 0.0, ..d }, "v_max", "must be > 0"),
            (Params { t_delay: -0.1, ..d }, "t_delay", "must be >= 0"),
        ];
        for (p, param, rule) in cases {
            let e = refused(p);
            assert_eq!((e.param, e.rule), (param, rule), "{p:?}");
            let msg = e.to_string();
            assert!(msg.contains(param) && msg.contains(rule), "{msg}");
        }
    }

    #[test]
    fn boundary_values_are_accepted() {
        let d = Params::default();
        Params { n: 2.0, ..d }.validate().unwrap();
        Params {
            b_o: 1.0,
            b_i: Some(0.9),
            ..d
        }
        .validate()
        .unwrap();
        Params { r_s: 1.2501, ..d }.validate().unwrap();
        Params {
            r_s: 1000.0,
            b_o: 1000.0,
            c_o: 1000.0,
            ..d
        }
        .validate()
        .unwrap();
        Params {
            r_u: 1e-3,
            d_s: 0.0,
            b_i: Some(1e-3),
            c_i: Some(1e-3),
            margin: 1e-3,
            b_o: 1.0,
            c_o: 1.0,
            r_s: 1.0,
            ..d
        }
        .validate()
        .unwrap();
    }

    #[test]
    fn parses_from_toml_with_unknown_names_refused() {
        let p: Params = toml::from_str("n = 3.3\naggregate = \"extremal\"").unwrap();
        assert_eq!(p.n, 3.3);
        assert_eq!(p.aggregate, Aggregate::Extremal);
        assert_eq!(p.r_s, 10.0);
        let e = toml::from_str::<Params>("nn = 3.3")
            .unwrap_err()
            .to_string();
        assert!(e.contains("nn"), "{e}");
    }

    #[test]
    fn braking_distance_adds_latency() {
        let p = Params {
            t_delay: 0.1,
            ..Params::default()
        };
        assert!((p.braking_distance(2.0) - (2.0 + 0.2)).abs() < 1e-6);
    }
}
