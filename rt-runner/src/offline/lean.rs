//! The lean offline cycle: the physics of one in-process [`Bench`](crate::bench::Bench)
//! cycle without the rig safety supervisor, for studies of 10^5 cases.
//!
//! A study runs a virtual rig: the in-process actuators always answer, never lie about
//! their mode, have no stroke, no pressure and no heartbeat, and the following-error
//! monitor compares the actuator model with itself. With the offline engine's
//! `SafetyLimits::default()` the only interlock that can change what the plant sees is
//! `plant_diverged`, and [`offline::run_case`](super::run_case) stops the case on the very
//! cycle it trips. Everything else the supervisor does per cycle (lifecycle, detectors,
//! the monitor's second actuator model, the cycle record) is work a study throws away:
//! about half of a study case's time in `perf`.
//!
//! What is kept, in the Bench's order: read the measured force (the two actuator models
//! stepped on last cycle's command), observe the plant, the sensors and their seeded
//! noise, the control law's own `update`, the bumpless enable ramp, the command envelope,
//! the metrics sample, the plant step. The Bench's connect phase is reproduced where it
//! touches the physics: it draws the sensor noise once per connect cycle and the
//! actuators sit at exactly zero. The envelope check on the observed state runs once per
//! cycle, as |v| ≤ limit on the nine values (the full check only to name a violation).
//! A study accumulates only the metrics it keeps ([`KeptMetrics`]). `offline_lean` tests
//! check every metric bit for bit against `run_case`.

use controller::{finite_or_zero, BumplessEnable, CommandEnvelope, ControlLaw, EnvelopeFlags};
use plant::{
    EnvelopeViolation, IsoWeighting, MetricSample, MetricsAccumulator, PhysicalEnvelope,
    RideMetrics, WeightingFilter,
};

use super::{mode_name, Divergence};
use crate::bench::SafetyLimits;
use crate::config::ModelSetup;
pub use crate::virtual_car::MetricSink;
use crate::virtual_car::VirtualCar;
use controller::SimulatedActuator;

/// Cycles the in-process `Bench` spends before its first plant cycle with `limits`: it
/// needs `ready_cycles` consecutive ready reports (a virtual rig is ready from its first
/// cycle), then one cycle Ready → Armed; the Armed → Active cycle is the first plant
/// cycle. Each of these cycles draws the sensor noise once.
pub fn virtual_rig_connect_cycles(limits: &SafetyLimits) -> u64 {
    u64::from(limits.ready_cycles) + 1
}

/// The accumulators behind the metrics a study keeps ([`Metric`]), with the
/// arithmetic of [`MetricsAccumulator`] and [`Metric::of`] in the same order,
/// so every value has the same bits. What each metric needs:
///
/// | metric | accumulator |
/// | --- | --- |
/// | `rms_acc_mps2` | Σ a², n |
/// | `rms_pitch_rad` | Σ φ², n |
/// | `peak_acc_mps2` | max \|a\| |
/// | `peak_force_n` | max \|F\| per axle |
/// | `wk_rms_mps2` | the ISO 2631 Wk chain (4 biquads) on a, Σ (Wk a)², n |
/// | `rms_tyre_force_n` | Σ F_tyre² per axle, n |
/// | `peak_wheel_hop_m` | max \|x\| per wheel |
///
/// None needs the We pitch chain (3 more biquads), VDV, MTVV, the crest factor, the
/// settling time, deflections, lift-off or unloaded time, which the full accumulator
/// updates every cycle: they are left out.
#[derive(Debug, Clone, Copy)]
pub struct KeptMetrics {
    pub(super) n: u64,
    pub(super) sum_acc2: f64,
    pub(super) sum_pitch2: f64,
    pub(super) peak_acc: f64,
    pub(super) peak_force: [f64; 2],
    pub(super) wk: WeightingFilter,
    pub(super) sum_wk2: f64,
    pub(super) sum_dyn_tyre2: [f64; 2],
    pub(super) peak_wheel: [f64; 2],
}

impl KeptMetrics {
    /// Fresh accumulators for samples every `dt_s` (the Wk filter is designed for it).
    pub fn new(dt_s: f64) -> Self {
        Self {
            n: 0,
            sum_acc2: 0.0,
            sum_pitch2: 0.0,
            peak_acc: 0.0,
            peak_force: [0.0; 2],
            wk: WeightingFilter::new(IsoWeighting::Wk, dt_s),
            sum_wk2: 0.0,
            sum_dyn_tyre2: [0.0; 2],
            peak_wheel: [0.0; 2],
        }
    }

    /// The value of the kept metric `metric`: the same bits as [`Metric::of`] on the full
    /// [`RideMetrics`].
    pub fn value(&self, metric: Metric) -> f64 {
        let n = self.n.max(1) as f64;
        let max2 = |a: [f64; 2]| a[0].abs().max(a[1].abs());
        match metric {
            Metric::RmsAcc => (self.sum_acc2 / n).sqrt(),
            Metric::RmsPitch => (self.sum_pitch2 / n).sqrt(),
            Metric::PeakAcc => self.peak_acc,
            Metric::PeakForce => max2(self.peak_force),
            Metric::WkRms => (self.sum_wk2 / n).sqrt(),
            Metric::RmsTyreForce => max2(self.sum_dyn_tyre2.map(|s| (s / n).sqrt())),
            Metric::PeakWheelHop => max2(self.peak_wheel),
        }
    }
}

/// A metric a study can keep, each for the passive and the active run. Parsed from
/// its name ([`Metric::name`]); an unknown name is an error listing the valid ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Metric {
    /// `rms_acc_mps2`: RMS body acceleration, m/s².
    RmsAcc,
    /// `rms_pitch_rad`: RMS pitch, rad.
    RmsPitch,
    /// `peak_acc_mps2`: peak |body acceleration|, m/s².
    PeakAcc,
    /// `peak_force_n`: peak |actuator force|, N, the larger axle.
    PeakForce,
    /// `wk_rms_mps2`: ISO 2631-1 Wk-weighted RMS body acceleration, m/s².
    WkRms,
    /// `rms_tyre_force_n`: RMS dynamic tyre force, N, the larger axle.
    RmsTyreForce,
    /// `peak_wheel_hop_m`: peak wheel hop, m, the larger axle.
    PeakWheelHop,
}

impl Metric {
    /// Every metric, in the default column order.
    pub const ALL: [Metric; 7] = [
        Metric::RmsAcc,
        Metric::RmsPitch,
        Metric::PeakAcc,
        Metric::PeakForce,
        Metric::WkRms,
        Metric::RmsTyreForce,
        Metric::PeakWheelHop,
    ];

    /// The name in study files and CSV headers.
    pub const fn name(self) -> &'static str {
        match self {
            Metric::RmsAcc => "rms_acc_mps2",
            Metric::RmsPitch => "rms_pitch_rad",
            Metric::PeakAcc => "peak_acc_mps2",
            Metric::PeakForce => "peak_force_n",
            Metric::WkRms => "wk_rms_mps2",
            Metric::RmsTyreForce => "rms_tyre_force_n",
            Metric::PeakWheelHop => "peak_wheel_hop_m",
        }
    }

    /// Its value in `m`.
    pub fn of(self, m: &plant::RideMetrics) -> f64 {
        let max2 = |a: [f64; 2]| a[0].abs().max(a[1].abs());
        match self {
            Metric::RmsAcc => m.rms_acc_mps2,
            Metric::RmsPitch => m.rms_pitch_rad,
            Metric::PeakAcc => m.peak_acc_mps2,
            Metric::PeakForce => max2(m.peak_force_n),
            Metric::WkRms => m.wk_body_acc.rms,
            Metric::RmsTyreForce => max2(m.rms_dynamic_tyre_force_n),
            Metric::PeakWheelHop => max2(m.peak_wheel_hop_m),
        }
    }
}

impl std::fmt::Display for Metric {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A metric name that is none of [`METRICS`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown metric `{0}`; expected any of {METRICS:?}")]
pub struct UnknownMetric(pub String);

impl std::str::FromStr for Metric {
    type Err = UnknownMetric;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Metric::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| UnknownMetric(s.to_string()))
    }
}

/// The names of [`Metric::ALL`], in order.
pub const METRICS: [&str; 7] = [
    Metric::ALL[0].name(),
    Metric::ALL[1].name(),
    Metric::ALL[2].name(),
    Metric::ALL[3].name(),
    Metric::ALL[4].name(),
    Metric::ALL[5].name(),
    Metric::ALL[6].name(),
];

impl MetricSink for KeptMetrics {
    #[inline]
    fn push(&mut self, s: &MetricSample) {
        self.n += 1;
        let a = s.body_acc_mps2.abs();
        self.sum_acc2 += s.body_acc_mps2 * s.body_acc_mps2;
        self.sum_pitch2 += s.pitch_rad * s.pitch_rad;
        if a > self.peak_acc {
            self.peak_acc = a;
        }
        for i in 0..2 {
            self.peak_wheel[i] = self.peak_wheel[i].max(s.wheel_disp_m[i].abs());
            self.peak_force[i] = self.peak_force[i].max(s.actuator_force_n[i].abs());
            self.sum_dyn_tyre2[i] += s.dynamic_tyre_force_n[i] * s.dynamic_tyre_force_n[i];
        }
        let y = self.wk.step(s.body_acc_mps2);
        self.sum_wk2 += y * y;
    }
}

/// One case's closed loop: the virtual car, the control law, the bumpless enable, the
/// command envelope and two actuator models, with the metric sink `M`; no I/O and no
/// allocation per cycle.
#[derive(Debug, Clone)]
pub struct LeanCase<M: MetricSink = MetricsAccumulator> {
    car: VirtualCar<M>,
    law: ControlLaw,
    bumpless: BumplessEnable,
    /// `bumpless.is_done()`, cached.
    bumpless_done: bool,
    envelope: CommandEnvelope,
    actuators: [SimulatedActuator; 2],
    /// The command written last cycle: what the actuators answer this cycle.
    command_n: [f64; 2],
    plant_envelope: PhysicalEnvelope,
    counters: LeanCounters,
}

/// The command envelope's counters, as in [`crate::bench::BenchCounters`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LeanCounters {
    /// Commands clipped to the force limit.
    pub force_clipped: u64,
    /// Commands rate-limited by the slew envelope.
    pub slew_limited: u64,
    /// Non-finite requests replaced by zero.
    pub non_finite: u64,
}

impl LeanCounters {
    /// Counts what the command envelope did to one command.
    #[inline]
    fn count(&mut self, flags: &EnvelopeFlags) {
        for i in 0..2 {
            self.force_clipped += flags.force_clipped[i] as u64;
            self.slew_limited += flags.slew_limited[i] as u64;
            self.non_finite += flags.non_finite[i] as u64;
        }
    }
}

/// What [`run_lean_case`] returns.
#[derive(Debug, Clone)]
pub struct LeanOutcome {
    /// Every metric (up to and including the diverged cycle when the case diverged).
    pub metrics: RideMetrics,
    /// Set when the plant diverged: the case stopped there and failed.
    pub divergence: Option<Divergence>,
    /// Plant cycles completed (the diverged cycle, whose sample the metrics count, is
    /// not one of them).
    pub plant_cycles: u64,
    /// The command envelope's counters.
    pub counters: LeanCounters,
}

impl LeanOutcome {
    /// The plant diverged: the case failed.
    pub fn diverged(&self) -> bool {
        self.divergence.is_some()
    }
}

impl LeanCase<MetricsAccumulator> {
    /// A case for a resolved model (validated with its config), at the state the
    /// in-process `Bench` is in at its first plant cycle, with every metric.
    pub fn new(setup: &ModelSetup) -> Self {
        Self::with_metrics(setup, crate::virtual_car::every_metric(setup))
    }

    /// The metrics so far.
    pub fn metrics(&self) -> RideMetrics {
        self.car.metrics()
    }
}

impl<M: MetricSink> LeanCase<M> {
    /// [`LeanCase::new`] with the metric samples going to `metrics`.
    pub fn with_metrics(setup: &ModelSetup, metrics: M) -> Self {
        let limits = SafetyLimits::default();
        let a = setup.actuator;
        let mut car = VirtualCar::with_metrics(setup, metrics);
        // The Bench draws the noise every cycle whatever its phase; the draws do not
        // depend on the values they are added to.
        car.skip_noise(virtual_rig_connect_cycles(&limits));
        Self {
            car,
            law: setup.control_law(),
            // The Bench starts the ramp from the measured force at enable, which a rig
            // that has only seen Disabled commands holds at exactly zero: `new` starts
            // it there.
            bumpless: BumplessEnable::new(
                limits.enable_ramp_slew_n_per_s(a.max_slew_n_per_s),
                setup.dt_s,
            )
            .expect("enable slew validated with the config"),
            bumpless_done: false,
            envelope: CommandEnvelope::new(a.max_force_n, a.max_slew_n_per_s, setup.dt_s)
                .expect("actuator limits validated with the config"),
            // Stepped on zero through the connect phase, the models stay at exactly 0.
            actuators: [SimulatedActuator::new(a, setup.rig, setup.dt_s); 2],
            command_n: [0.0; 2],
            plant_envelope: limits.plant_envelope,
            counters: LeanCounters::default(),
        }
    }

    /// Plant cycles run so far.
    pub fn plant_cycles(&self) -> u64 {
        self.car.plant_cycles()
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.car.time_s()
    }

    /// The metric sink.
    pub fn sink(&self) -> &M {
        self.car.sink()
    }

    /// The command envelope's counters so far.
    pub fn counters(&self) -> LeanCounters {
        self.counters
    }

    /// One cycle. `Err` when the observed state was non-finite or outside the physical
    /// envelope: the cycle's metric sample is then counted (as the Bench counts it) and
    /// the case is over; cycling on is meaningless.
    #[inline]
    pub fn cycle(&mut self) -> Result<(), EnvelopeViolation> {
        let mut applied_n = [0.0; 2];
        for (i, m) in self.actuators.iter_mut().enumerate() {
            applied_n[i] = m.step(self.command_n[i]);
        }
        let out = self.car.observe(applied_n);
        let inside = self.plant_envelope.check(&out.state, out.body_acc_mps2);
        let sensors = self.car.sensors(&out, applied_n);
        self.car.sample(&out, applied_n);
        inside?;
        let output = self.law.update(&sensors);
        // Once both axles have handed over, the ramp passes the request through (a
        // non-finite one as zero); skipping its state also skips a store-forwarding
        // stall on its output array, ~6% of a study case in `perf`.
        let request = if self.bumpless_done {
            output.force_request_n.map(finite_or_zero)
        } else {
            let r = self.bumpless.apply(output.force_request_n);
            self.bumpless_done = self.bumpless.is_done();
            r
        };
        let (command_n, flags) = self.envelope.apply(request);
        self.counters.count(&flags);
        self.command_n = command_n;
        self.car.advance(applied_n);
        Ok(())
    }
}

/// Runs `case` for `horizon_s`; the divergence if it diverged.
fn run_to_end<M: MetricSink>(
    case: &mut LeanCase<M>,
    setup: &ModelSetup,
    horizon_s: f64,
) -> Option<Divergence> {
    let cycles = (horizon_s / setup.dt_s).round() as u64;
    while case.plant_cycles() < cycles {
        // A stop signal cuts a long case short; the command then exits 128 + N (130 for SIGINT).
        if case.plant_cycles().is_multiple_of(4096) && crate::process::stop_requested() {
            break;
        }
        let t_s = case.time_s();
        if let Err(v) = case.cycle() {
            return Some(Divergence::new(
                mode_name(setup.mode),
                case.plant_cycles(),
                t_s,
                v,
            ));
        }
    }
    None
}

/// Runs one case for `horizon_s` with the lean cycle: the same metrics, bit for bit, and
/// the same divergence as [`super::run_case`], without the rig supervisor.
pub fn run_lean_case(setup: &ModelSetup, horizon_s: f64) -> LeanOutcome {
    let mut case = LeanCase::new(setup);
    let divergence = run_to_end(&mut case, setup, horizon_s);
    LeanOutcome {
        metrics: case.metrics(),
        divergence,
        plant_cycles: case.plant_cycles(),
        counters: case.counters,
    }
}

/// [`run_lean_case`] accumulating only what a study keeps ([`KeptMetrics`]): the kept
/// values and the divergence are the same bits.
pub fn run_kept_case(setup: &ModelSetup, horizon_s: f64) -> (KeptMetrics, Option<Divergence>) {
    let mut case = LeanCase::with_metrics(setup, KeptMetrics::new(setup.dt_s));
    let divergence = run_to_end(&mut case, setup, horizon_s);
    (case.car.into_sink(), divergence)
}
