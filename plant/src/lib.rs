//! The 4-DOF half-car plant of the reference paper: parameters (Table 4), equations of
//! motion (5)–(10), a fixed-step RK4 integrator, road profiles (eq. 11 and more),
//! modal analysis (Table 5) and ride metrics (Section III-N), plus the checks that keep
//! a run honest: RK4 step stability ([`stability`]) and a physical envelope on the state
//! ([`envelope`]).
//!
//! Pure, deterministic numerics: no I/O, and [`HalfCarPlant::step`] never allocates.
#![warn(missing_docs)]

pub mod comfort;
pub mod envelope;
pub mod integrator;
pub mod kalman;
pub mod lanes;
pub mod lqr;
pub mod metrics;
pub mod modal;
pub mod model;
pub mod params;
pub mod road;
pub mod stability;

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
