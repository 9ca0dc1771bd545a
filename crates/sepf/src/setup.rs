//! Everything about a step that does not depend on the points: the command
//! and motion SEPFs for this velocity and command, the clamped command, and
//! how `v_ca` turns into `v_ref`. Every evaluation path (the reference, the
//! kernels) starts from a [`StepSetup`].

use crate::geometry::{clamp_norm, Frame, Sepf, SepfKind, SuperEllipsoid, EPS_SPEED};
use crate::output::{Diagnostics, EvalPath};
use crate::params::Params;
use glam::Vec3;

/// Everything about a step that does not depend on the points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepSetup {
    /// The parameters of the step (validated).
    pub params: Params,
    /// Current velocity, body frame.
    pub v: Vec3,
    /// Command after clamping to `v_max`.
    pub v_in: Vec3,
    /// The command was longer than `v_max` and was clamped.
    pub command_clamped: bool,
    /// `v` or `v_in` was non-finite (or overflowed): both are taken as zero
    /// and the step yields `v_ref = 0`.
    pub invalid_input: bool,
    /// Braking distance at the current speed, `|v|² / (2 a_max) + |v|
    /// t_delay`, m: it lengthens the inner super-ellipsoids so the vehicle
    /// can stop before a point in full effect.
    pub d_min: f32,
    /// The SEPF along the command, when there is one (`|v_in|` above
    /// `EPS_SPEED`).
    pub command: Option<Sepf>,
    /// The SEPF along the velocity, when the vehicle moves (`|v|` above
    /// `EPS_SPEED`).
    pub motion: Option<Sepf>,
}

impl StepSetup {
    /// Sets up the command and motion SEPFs for velocity `v` and command `v_in`.
    /// `params` must be valid (see [`Params::validate`]).
    pub fn new(params: &Params, v: Vec3, v_in: Vec3) -> StepSetup {
        // A finite vector whose length overflows (|v| ~ 1e36) is as unusable
        // as a NaN one (found by fuzzing: it made the reference return NaN).
        let invalid_input = !(v.is_finite()
            && v_in.is_finite()
            && v.length().is_finite()
            && v_in.length().is_finite());
        let (v, v_in_raw) = if invalid_input {
            (Vec3::ZERO, Vec3::ZERO)
        } else {
            (v, v_in)
        };
        let v_in = clamp_norm(v_in_raw, params.v_max);
        let command_clamped = v_in != v_in_raw;
        let speed = v.length();
        let d_min = params.braking_distance(speed);
        let cmd_speed = v_in.length();
        let has_command = cmd_speed > EPS_SPEED;

        let b_i = params.inner_width();
        let c_i = params.inner_height();
        let make = |kind, axis: Vec3, magnitude: f32, a_fo: f32| {
            let wanted = params.r_u + params.d_s + d_min;
            let limit = a_fo - params.margin;
            Sepf {
                kind,
                frame: Frame::from_axis(axis),
                magnitude,
                outer: SuperEllipsoid {
                    a_front: a_fo,
                    a_back: params.b_o,
                    b: params.b_o,
                    c: params.c_o,
                },
                inner: SuperEllipsoid {
                    a_front: wanted.min(limit),
                    a_back: b_i,
                    b: b_i,
                    c: c_i,
                },
                clamped: wanted > limit,
            }
        };
        let command =
            has_command.then(|| make(SepfKind::Command, v_in / cmd_speed, cmd_speed, params.r_s));
        let motion = (speed > EPS_SPEED).then(|| {
            let a_fo = if has_command { params.r_s } else { params.b_o };
            make(SepfKind::Motion, v / speed, speed, a_fo)
        });
        StepSetup {
            params: *params,
            v,
            v_in,
            command_clamped,
            invalid_input,
            d_min,
            command,
            motion,
        }
    }

    /// The SEPFs that exist this step, command first.
    pub fn sepfs(&self) -> impl Iterator<Item = &Sepf> {
        self.command.iter().chain(self.motion.iter())
    }

    /// The frame `axial` combines the two SEPFs in: the command SEPF's, else
    /// the motion SEPF's.
    pub fn combination_frame(&self) -> Option<Frame> {
        self.command.or(self.motion).map(|s| s.frame)
    }

    /// `v_ref` from `v_ca`, with the clamp flag.
    pub fn reference(&self, v_ca: Vec3) -> (Vec3, bool) {
        if self.invalid_input {
            return (Vec3::ZERO, false);
        }
        let raw = self.v_in - v_ca;
        let v_ref = clamp_norm(raw, self.params.v_max);
        (v_ref, v_ref != raw)
    }

    pub(crate) fn diagnostics(&self, path: EvalPath) -> Diagnostics {
        Diagnostics {
            points_used: 0,
            points_skipped: 0,
            skipped_nonfinite: 0,
            skipped_origin: 0,
            skipped_far: 0,
            points_active: 0,
            clamped: self.sepfs().any(|s| s.clamped),
            command_clamped: self.command_clamped,
            reference_clamped: false,
            invalid_input: self.invalid_input,
            command_active: self.command.is_some(),
            motion_active: self.motion.is_some(),
            d_min: self.d_min,
            nearest: None,
            limiting_direction: None,
            limiting_strength: 0.0,
            limiting_sepf: None,
            path,
        }
    }
}
