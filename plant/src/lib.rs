//! The 4-DOF half-car plant of the reference paper: parameters (Table 4), equations of
//! motion (5)–(10) with the paper's linear tyre or a unilateral one that may leave the road
//! ([`model`]), road profiles (eq. 11 and more), modal analysis (Table 5), ride metrics
//! (Section III-N) and the ISO 2631-1 comfort weightings ([`comfort`]).
//!
//! Integration ([`integrator`]): fixed-step RK4 (either tyre, contact events located inside
//! the step), its precomputed affine map for the linear tyre, and that map batched over
//! cases ([`lanes`] holds the batched plants). Offline design, run once per config: the
//! LQR ([`lqr`], optionally with the actuator and the Wk filter in the model) and the
//! steady-state Kalman observer of the LQG law ([`kalman`]). And the checks that keep a
//! run honest: RK4 step stability ([`stability`]) and a physical envelope on the state
//! ([`envelope`]).
//!
//! Pure, deterministic numerics: no I/O, and [`HalfCarPlant::step`] never allocates.
#![warn(missing_docs)]

pub mod actuator_design;
pub mod comfort;
pub mod envelope;
pub mod ident;
pub mod integrator;
pub mod kalman;
pub mod lanes;
pub mod lqr;
pub mod margins;
pub mod metrics;
pub mod modal;
pub mod model;
pub mod params;
pub mod road;
pub mod stability;

pub use actuator_design::{ActuatorCompensation, ActuatorDesignModel, DesignValve};
pub use comfort::{IsoWeighting, WeightedAccumulator, WeightedMetrics, WeightingFilter};
pub use envelope::{EnvelopeQuantity, EnvelopeViolation, PhysicalEnvelope};
pub use integrator::{AffineBatch, AffineStep, HalfCarPlant, PlantOutputs};
pub use kalman::{ObserverDesign, ObserverKind, ObserverSpec, SensorNoise};
pub use lqr::{LqrDesign, LqrError, LqrWeights};
pub use metrics::{MetricSample, MetricsAccumulator, RideMetrics};
pub use model::{Contact, HalfCarModel, StateVector, TyreModel};
pub use params::{ParamError, VehicleParams};
pub use road::{
    Haversine, Iso8608Class, Iso8608Spec, RoadError, RoadInput, RoadProfile, SineSweep,
    TabulatedRoad,
};
pub use stability::{
    check_step, max_stable_dt_s, step_is_stable, ModeAmplification, StepStability, UnstableStep,
};
