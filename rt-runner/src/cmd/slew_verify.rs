//! `rt-runner slew-verify`: characterises the rig with step, ramp and chirp force
//! commands and checks it against the configured limits (slew, force, bandwidth).
//!
//! This is a rig-characterisation mode, not a closed-loop run: the commands bypass the
//! controller. To see the rig's own slew limiter the command must move faster than the
//! rig's rated slew, so the commands pass through a separate *test envelope*: the same
//! force limit as the config (a command never exceeds ±`actuator.max_force_n`), but a
//! command slew of `--test-slew-factor` × `actuator.max_slew_n_per_s` (default 4, at
//! most 10). The CAN link's own guard is built with that test envelope, so no frame
//! leaves the runner outside it. The chirp stays inside the normal envelope. On a
//! non-virtual interface the mode refuses to run without `--allow-real-rig`. The
//! reasoning is in `docs/can.md`.
//!
//! Feedback sample j is the rig's answer to command j (the rig steps once per command),
//! so the analysis works in command periods (`run.period_us`) and does not depend on
//! wall-clock pacing.

use std::fmt::Write as _;

use can_protocol::Node;
use controller::{ActuatorCommand, CommandEnvelope};
use serde_json::json;

use crate::cmd::args::CanTargetArgs;
pub use crate::cmd::verdict::Criterion;
use crate::cmd::verdict::{self, VerifyArgs};
use crate::process::{self, CmdError, CmdResult};
use crate::rt::monotonic_now_ns;
use crate::transport::can::{CanActuators, CanLinkConfig, RawCanSocket, ALL_ERRORS_MASK};
use crate::transport::ActuatorLink;

/// `rt-runner slew-verify` options.
#[derive(Debug, Clone, clap::Args)]
pub struct SlewVerifyArgs {
    /// The rig whose `[actuator]` limits are verified: config, interface, base id,
    /// `--spawn-rig`.
    #[command(flatten)]
    pub target: CanTargetArgs,
    /// `--junit`, `--json`.
    #[command(flatten)]
    pub report: VerifyArgs,
    /// Step amplitude as a fraction of `actuator.max_force_n` (0.1..=1).
    #[arg(long, default_value_t = 0.8)]
    pub step_fraction: f64,
    /// Command slew of the test envelope as a multiple of the configured slew (1..=10).
    #[arg(long, default_value_t = 4.0)]
    pub test_slew_factor: f64,
    /// Accepted excess of the measured slew over the configured one (fraction).
    #[arg(long, default_value_t = 0.05)]
    pub slew_tol: f64,
    /// The rig must reach at least this fraction of the configured slew.
    #[arg(long, default_value_t = 0.75)]
    pub slew_reach: f64,
    /// Accepted force overshoot over `actuator.max_force_n` (fraction).
    #[arg(long, default_value_t = 0.01)]
    pub force_tol: f64,
    /// Accepted relative error of the tracked ramp slope.
    #[arg(long, default_value_t = 0.10)]
    pub ramp_tol: f64,
    /// Accepted relative error of the −3 dB bandwidth.
    #[arg(long, default_value_t = 0.20)]
    pub bandwidth_tol: f64,
    /// Chirp length, s (longer: finer frequency resolution).
    #[arg(long, default_value_t = 4.0)]
    pub chirp_s: f64,
}

/// The limits being verified and the test envelope.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VerifyPlan {
    /// Command period, s.
    pub dt_s: f64,
    /// Configured force limit, N.
    pub max_force_n: f64,
    /// Configured slew limit, N/s.
    pub max_slew_n_per_s: f64,
    /// Configured bandwidth, Hz.
    pub bandwidth_hz: f64,
    /// Step amplitude, N.
    pub step_n: f64,
    /// Command slew of the test envelope, N/s.
    pub test_slew_n_per_s: f64,
    /// Chirp length, s.
    pub chirp_s: f64,
    /// Tolerances.
    pub tol: Tolerances,
}

/// Acceptance bands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerances {
    /// Slew may exceed the limit by this fraction.
    pub slew_over: f64,
    /// Slew must reach this fraction of the limit.
    pub slew_reach: f64,
    /// Force may exceed the limit by this fraction.
    pub force_over: f64,
    /// Ramp slope relative error.
    pub ramp: f64,
    /// Bandwidth relative error.
    pub bandwidth: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Self {
            slew_over: 0.05,
            slew_reach: 0.75,
            force_over: 0.01,
            ramp: 0.10,
            bandwidth: 0.20,
        }
    }
}

impl VerifyPlan {
    /// A plan for the limits of `cfg` with default step size, test slew and tolerances.
    pub fn new(max_force_n: f64, max_slew_n_per_s: f64, bandwidth_hz: f64, dt_s: f64) -> Self {
        Self {
            dt_s,
            max_force_n,
            max_slew_n_per_s,
            bandwidth_hz,
            step_n: 0.8 * max_force_n,
            test_slew_n_per_s: 4.0 * max_slew_n_per_s,
            chirp_s: 4.0,
            tol: Tolerances::default(),
        }
    }

    /// Highest chirp frequency: 4× the bandwidth, at most 40% of the sample rate.
    pub fn chirp_end_hz(&self) -> f64 {
        (4.0 * self.bandwidth_hz).min(0.4 / self.dt_s)
    }

    /// Chirp amplitude: small enough that its slew stays at half the configured limit.
    pub fn chirp_amplitude_n(&self) -> f64 {
        (0.02 * self.max_force_n)
            .min(0.5 * self.max_slew_n_per_s / (2.0 * std::f64::consts::PI * self.chirp_end_hz()))
    }

    /// Ramp rate of the tracking test: half the configured slew, N/s.
    pub fn ramp_rate_n_per_s(&self) -> f64 {
        0.5 * self.max_slew_n_per_s
    }
}

/// A labelled slice of the command sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Segment {
    /// Name.
    pub name: &'static str,
    /// First sample.
    pub start: usize,
    /// One past the last sample.
    pub end: usize,
}

/// The command sequence (same force on both actuators) and its segments.
#[derive(Debug, Clone, Default)]
pub struct Program {
    /// Force command per period, N (already inside the test envelope).
    pub commands_n: Vec<f64>,
    /// Segments.
    pub segments: Vec<Segment>,
}

impl Program {
    /// The segment called `name`.
    pub fn segment(&self, name: &str) -> Option<Segment> {
        self.segments.iter().copied().find(|s| s.name == name)
    }
}

/// Builds the step, peak, ramp and chirp sequence. Every value passes through the test
/// envelope, so |F| ≤ max force and |ΔF| ≤ test slew · dt hold by construction.
pub fn build_program(plan: &VerifyPlan) -> Program {
    let dt = plan.dt_s;
    let n = |s: f64| (s / dt).round().max(1.0) as usize;
    let mut env = CommandEnvelope::new(plan.max_force_n, plan.test_slew_n_per_s, dt)
        .expect("validated limits");
    let mut p = Program::default();
    let mut targets: Vec<f64> = Vec::new();
    let seg = |p: &mut Program,
               targets: &mut Vec<f64>,
               name: &'static str,
               body: &mut dyn FnMut(&mut Vec<f64>)| {
        let start = targets.len();
        body(targets);
        p.segments.push(Segment {
            name,
            start,
            end: targets.len(),
        });
    };
    let hold = |t: &mut Vec<f64>, v: f64, secs: f64| t.extend(std::iter::repeat_n(v, n(secs)));
    seg(&mut p, &mut targets, "settle", &mut |t| hold(t, 0.0, 0.02));
    let a = plan.step_n;
    seg(&mut p, &mut targets, "step", &mut |t| {
        hold(t, a, 0.1);
        hold(t, -a, 0.1);
        hold(t, 0.0, 0.1);
    });
    let f = plan.max_force_n;
    seg(&mut p, &mut targets, "peak", &mut |t| {
        hold(t, f, 0.06);
        hold(t, -f, 0.06);
        hold(t, 0.0, 0.06);
    });
    let rate = plan.ramp_rate_n_per_s();
    seg(&mut p, &mut targets, "ramp", &mut |t| {
        let k = n(a / rate);
        t.extend((1..=k).map(|i| a * i as f64 / k as f64));
        hold(t, a, 0.06);
        t.extend((0..k).rev().map(|i| a * i as f64 / k as f64));
        hold(t, 0.0, 0.06);
    });
    let (f0, f1, amp) = (1.0, plan.chirp_end_hz(), plan.chirp_amplitude_n());
    let dur = plan.chirp_s;
    seg(&mut p, &mut targets, "chirp", &mut |t| {
        let m = n(dur);
        let k = (f1 / f0).ln() / dur;
        for i in 0..m {
            let ts = i as f64 * dt;
            // Tukey window (10% cosine tapers) so the chirp starts and ends at zero.
            let edge = 0.1 * dur;
            let w = if ts < edge {
                0.5 - 0.5 * (std::f64::consts::PI * ts / edge).cos()
            } else if ts > dur - edge {
                0.5 - 0.5 * (std::f64::consts::PI * (dur - ts) / edge).cos()
            } else {
                1.0
            };
            let phase = 2.0 * std::f64::consts::PI * f0 * ((k * ts).exp() - 1.0) / k;
            t.push(amp * w * phase.sin());
        }
        hold(t, 0.0, 0.05);
    });
    p.commands_n = targets.iter().map(|&r| env.apply([r, r]).0[0]).collect();
    p
}

/// Feedback of a program run.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// Measured force per axle and command, N (held over lost answers).
    pub measured_n: [Vec<f64>; 2],
    /// Answers that did not arrive or were invalid.
    pub lost: u64,
}

/// A stop signal ended [`run_program`] (after the ramp to zero): the command exits 128 + N (130 for SIGINT).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("stopped by a signal")]
pub struct Stopped;

/// Drives `link` through `program` (enabled, same force on both axles), waiting up to
/// `timeout_ns` for each answer, then ramps to zero at `ramp_step_n` per command and
/// disables.
pub fn run_program<A: ActuatorLink>(
    link: &mut A,
    program: &Program,
    timeout_ns: u64,
    ramp_step_n: f64,
) -> Result<Recording, Stopped> {
    let mut rec = Recording::default();
    let mut last = [0.0f64; 2];
    let mut k = 0u64;
    for &u in &program.commands_n {
        if process::stop_requested() {
            break;
        }
        let cmd = ActuatorCommand {
            force_n: [u, u],
            enabled: [true; 2],
        };
        let _ = link.write_command(k, &cmd);
        k += 1;
        match link.read_feedback(k, monotonic_now_ns().saturating_add(timeout_ns)) {
            Ok(fb) => last = fb.measured_force_n,
            Err(_) => rec.lost += 1,
        }
        rec.measured_n[0].push(last[0]);
        rec.measured_n[1].push(last[1]);
    }
    // Back to zero inside the normal envelope, then disabled.
    let mut u = program.commands_n.last().copied().unwrap_or(0.0);
    while u != 0.0 {
        u = if u.abs() <= ramp_step_n {
            0.0
        } else {
            u - ramp_step_n * u.signum()
        };
        let _ = link.write_command(
            k,
            &ActuatorCommand {
                force_n: [u, u],
                enabled: [true; 2],
            },
        );
        k += 1;
        let _ = link.read_feedback(k, monotonic_now_ns().saturating_add(timeout_ns));
    }
    for _ in 0..3 {
        let _ = link.write_command(k, &ActuatorCommand::default());
        k += 1;
        let _ = link.read_feedback(k, monotonic_now_ns().saturating_add(timeout_ns));
    }
    if process::stop_requested() {
        return Err(Stopped);
    }
    Ok(rec)
}

/// Largest slope over `w` samples within `seg`, N/s.
fn max_slew(y: &[f64], seg: Segment, w: usize, dt: f64) -> f64 {
    let end = seg.end.min(y.len());
    (seg.start..end.saturating_sub(w))
        .map(|j| (y[j + w] - y[j]).abs() / (w as f64 * dt))
        .fold(0.0, f64::max)
}

/// Least-squares slope of `y[a..b]`, per sample.
fn slope(y: &[f64], a: usize, b: usize) -> f64 {
    let n = (b - a) as f64;
    let mx = (a + b - 1) as f64 / 2.0;
    let my = y[a..b].iter().sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (j, v) in y.iter().enumerate().take(b).skip(a) {
        sxy += (j as f64 - mx) * (v - my);
        sxx += (j as f64 - mx).powi(2);
    }
    sxy / sxx
}

/// Gain |Y/U| at `f_hz` from single-bin DFTs of the chirp.
fn gain_at(u: &[f64], y: &[f64], f_hz: f64, dt: f64) -> f64 {
    let w = 2.0 * std::f64::consts::PI * f_hz * dt;
    let (mut ur, mut ui, mut yr, mut yi) = (0.0, 0.0, 0.0, 0.0);
    for (j, (a, b)) in u.iter().zip(y).enumerate() {
        let (s, c) = (w * j as f64).sin_cos();
        ur += a * c;
        ui -= a * s;
        yr += b * c;
        yi -= b * s;
    }
    (yr.hypot(yi)) / ur.hypot(ui)
}

/// −3 dB frequency of y over u (chirp), Hz; `None` if the gain never drops that far in
/// the analysed band. Also returns the band.
pub fn bandwidth_hz(
    u: &[f64],
    y: &[f64],
    dt: f64,
    f_lo: f64,
    f_hi: f64,
) -> (Option<f64>, f64, f64) {
    let m = 80;
    let freqs: Vec<f64> = (0..m)
        .map(|i| f_lo * (f_hi / f_lo).powf(i as f64 / (m - 1) as f64))
        .collect();
    let g: Vec<f64> = freqs.iter().map(|&f| gain_at(u, y, f, dt)).collect();
    let g0 = g[..5].iter().sum::<f64>() / 5.0;
    let target = g0 / std::f64::consts::SQRT_2;
    for i in 1..m {
        if g[i] < target {
            // Interpolate in log frequency between the bracketing points.
            let (la, lb) = (freqs[i - 1].ln(), freqs[i].ln());
            let t = ((g[i - 1] - target) / (g[i - 1] - g[i])).clamp(0.0, 1.0);
            return (Some((la + t * (lb - la)).exp()), f_lo, f_hi);
        }
    }
    (None, f_lo, f_hi)
}

/// Compares a recording with the plan's limits.
pub fn analyse(plan: &VerifyPlan, program: &Program, rec: &Recording) -> Vec<Criterion> {
    let dt = plan.dt_s;
    let tol = plan.tol;
    let mut out = Vec::new();
    let total = program.commands_n.len() as f64;
    out.push(Criterion::new(
        "feedback",
        "both",
        rec.lost as f64,
        0.0,
        (0.001 * total).floor(),
        "lost answers",
        format!("{} of {} answers lost or invalid", rec.lost, total),
    ));
    let tau_samples =
        ((1.0 / (2.0 * std::f64::consts::PI * plan.bandwidth_hz)) / dt).ceil() as usize;
    for (ax, name) in [(0usize, "front"), (1, "rear")] {
        let y = &rec.measured_n[ax];
        if let Some(s) = program.segment("step") {
            let v = max_slew(y, s, 4, dt);
            let lim = plan.max_slew_n_per_s;
            out.push(Criterion::new(
                "slew_rate",
                name,
                v / 1e3,
                lim * tol.slew_reach / 1e3,
                lim * (1.0 + tol.slew_over) / 1e3,
                "kN/s",
                format!(
                    "max slope over 4 samples during ±{:.0} N steps commanded at {:.0} kN/s; limit {:.0} kN/s",
                    plan.step_n,
                    plan.test_slew_n_per_s / 1e3,
                    lim / 1e3
                ),
            ));
        }
        if let Some(s) = program.segment("peak") {
            let end = s.end.min(y.len());
            let v = y[s.start..end].iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let lim = plan.max_force_n;
            out.push(Criterion::new(
                "peak_force",
                name,
                v,
                lim * 0.98,
                lim * (1.0 + tol.force_over),
                "N",
                format!("largest |force| with ±{lim:.0} N commanded; limit {lim:.0} N"),
            ));
        }
        if let Some(s) = program.segment("ramp") {
            let rate = plan.ramp_rate_n_per_s();
            let k = (plan.step_n / rate / dt).round() as usize;
            // Skip the lag's start-up (5 τ) before fitting.
            let a = s.start + (5 * tau_samples).max(5).min(k / 2);
            let b = (s.start + k).min(y.len());
            let v = if b > a + 2 {
                slope(y, a, b) / dt
            } else {
                f64::NAN
            };
            out.push(Criterion::new(
                "ramp_tracking",
                name,
                v / 1e3,
                rate * (1.0 - tol.ramp) / 1e3,
                rate * (1.0 + tol.ramp) / 1e3,
                "kN/s",
                format!("fitted slope of a {:.0} kN/s command ramp", rate / 1e3),
            ));
        }
        if let Some(s) = program.segment("chirp") {
            let end = s.end.min(y.len());
            let u = &program.commands_n[s.start..end];
            let (f_lo, f_hi) = (2.0, plan.chirp_end_hz() / 1.3);
            let (bw, lo, hi) = bandwidth_hz(u, &y[s.start..end], dt, f_lo, f_hi);
            let b = plan.bandwidth_hz;
            let detail = match bw {
                Some(_) => format!(
                    "−3 dB point of |F_measured/F_command| from a {:.0} N chirp 1–{:.0} Hz",
                    plan.chirp_amplitude_n(),
                    plan.chirp_end_hz()
                ),
                None => format!("gain stayed above −3 dB from {lo:.1} to {hi:.1} Hz"),
            };
            out.push(Criterion::new(
                "bandwidth",
                name,
                bw.unwrap_or(f64::INFINITY),
                b * (1.0 - tol.bandwidth),
                b * (1.0 + tol.bandwidth),
                "Hz",
                detail,
            ));
        }
    }
    out
}

/// JUnit XML of the verdicts: one test case per criterion and axle.
pub fn junit_xml(suite: &str, criteria: &[Criterion], elapsed_s: f64, report_text: &str) -> String {
    verdict::junit_xml(
        "rt-runner slew-verify",
        suite,
        criteria,
        elapsed_s,
        report_text,
    )
}

/// The table.
pub fn report_text(iface: &str, plan: &VerifyPlan, criteria: &[Criterion]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "slew-verify on {iface}: limits ±{:.0} N, {:.0} kN/s, {:.1} Hz; steps ±{:.0} N at {:.0} kN/s (test envelope)",
        plan.max_force_n,
        plan.max_slew_n_per_s / 1e3,
        plan.bandwidth_hz,
        plan.step_n,
        plan.test_slew_n_per_s / 1e3
    );
    verdict::write_table(&mut s, criteria);
    s
}

pub(crate) fn run(args: &SlewVerifyArgs) -> Result<(Vec<Criterion>, String, String), CmdError> {
    let cfg_err = CmdError::refused;
    let fault = CmdError::fault;
    let cfg = args.target.resolve()?;
    args.report.check_outputs(&cfg)?;
    if !(0.1..=1.0).contains(&args.step_fraction) {
        return Err(cfg_err(format!(
            "--step-fraction {}: expected 0.1 to 1",
            args.step_fraction
        )));
    }
    if !(1.0..=10.0).contains(&args.test_slew_factor) {
        return Err(cfg_err(format!(
            "--test-slew-factor {}: expected 1 to 10",
            args.test_slew_factor
        )));
    }
    let iface = cfg.can.rig_iface().to_string();
    let a = &cfg.actuator;
    let mut plan = VerifyPlan::new(
        a.max_force_n,
        a.max_slew_n_per_s,
        a.bandwidth_hz,
        cfg.dt_s(),
    );
    plan.step_n = args.step_fraction * a.max_force_n;
    plan.test_slew_n_per_s = args.test_slew_factor * a.max_slew_n_per_s;
    if !(1.0..=60.0).contains(&args.chirp_s) {
        return Err(cfg_err(format!(
            "--chirp-s {}: expected 1 to 60 s",
            args.chirp_s
        )));
    }
    plan.chirp_s = args.chirp_s;
    plan.tol = Tolerances {
        slew_over: args.slew_tol,
        slew_reach: args.slew_reach,
        force_over: args.force_tol,
        ramp: args.ramp_tol,
        bandwidth: args.bandwidth_tol,
    };
    args.target.check_rig(
        "slew-verify",
        &cfg,
        &format!(
            "slew-verify commands ±{:.0} N steps at up to {:.0} kN/s (test envelope)",
            plan.step_n,
            plan.test_slew_n_per_s / 1e3
        ),
    )?;
    let _rig = args.target.spawn_rig(&cfg)?;
    let ids = crate::transport::can::id_map(&cfg).map_err(|e| cfg_err(e.to_string()))?;
    let sock = RawCanSocket::open(
        &iface,
        ids.rx_ids_from(Node::Runner, Node::Rig).as_slice(),
        ALL_ERRORS_MASK,
    )
    .map_err(|e| fault(e.to_string()))?;
    // The link's guard is the test envelope: same force limit, test slew.
    let link_cfg = CanLinkConfig::new(ids, plan.max_force_n, plan.test_slew_n_per_s, plan.dt_s);
    let mut link = CanActuators::new(sock, link_cfg).map_err(|e| fault(e.to_string()))?;
    link.set_frame_capture(false);
    let program = build_program(&plan);
    let t0 = std::time::Instant::now();
    let rec = run_program(
        &mut link,
        &program,
        args.target.timeout_ms * 1_000_000,
        plan.max_slew_n_per_s * plan.dt_s,
    )
    .map_err(|e| CmdError::interrupted(e.to_string()))?;
    let elapsed = t0.elapsed().as_secs_f64();
    let criteria = analyse(&plan, &program, &rec);
    let text = report_text(&iface, &plan, &criteria);
    let text = format!("{text}{}\n", link.counters().summary_line());
    let junit = junit_xml(&format!("slew-verify.{iface}"), &criteria, elapsed, &text);
    Ok((criteria, text, junit))
}

/// `rt-runner slew-verify`.
pub fn main(args: &SlewVerifyArgs) -> CmdResult {
    let (criteria, text, junit) = run(args)?;
    args.report.finish(
        &criteria,
        &text,
        &junit,
        |pass| json!({ "pass": pass, "criteria": criteria }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::InProcessActuators;
    use controller::ActuatorLimits;

    fn verify_against(rig: ActuatorLimits) -> Vec<Criterion> {
        let plan = VerifyPlan::new(5000.0, 200_000.0, 50.0, 1e-3);
        let program = build_program(&plan);
        let mut link = InProcessActuators::new(rig, 1e-3);
        let rec = run_program(&mut link, &program, 0, 200.0).unwrap();
        analyse(&plan, &program, &rec)
    }

    /// The axles every criterion is judged on.
    fn axles_of(name: &str) -> &'static [&'static str] {
        match name {
            "feedback" => &["both"],
            "slew_rate" | "peak_force" | "ramp_tracking" | "bandwidth" => &["front", "rear"],
            other => panic!("no criterion called {other}"),
        }
    }

    /// The verdict of criterion `name`; panics unless it was judged exactly once on each of
    /// its axles (a criterion that `analyse` left out must not read as a pass).
    fn verdict(c: &[Criterion], name: &str) -> bool {
        let judged: Vec<&Criterion> = c.iter().filter(|c| c.name == name).collect();
        let axles: Vec<&str> = judged.iter().map(|c| c.axle).collect();
        assert_eq!(
            axles,
            axles_of(name),
            "criterion {name}: judged on {axles:?}: {c:?}"
        );
        judged.iter().all(|c| c.pass)
    }

    /// Every criterion `analyse` must produce, once per axle.
    const CRITERIA: [&str; 5] = [
        "feedback",
        "slew_rate",
        "peak_force",
        "ramp_tracking",
        "bandwidth",
    ];

    #[test]
    fn verdict_refuses_a_missing_criterion() {
        let c = verify_against(ActuatorLimits::PAPER);
        let without_peak: Vec<Criterion> = c
            .iter()
            .filter(|c| c.name != "peak_force")
            .cloned()
            .collect();
        let r = std::panic::catch_unwind(|| verdict(&without_peak, "peak_force"));
        assert!(r.is_err(), "a missing criterion read as a verdict");
        let front_only: Vec<Criterion> = c
            .iter()
            .filter(|c| !(c.name == "bandwidth" && c.axle == "rear"))
            .cloned()
            .collect();
        assert!(std::panic::catch_unwind(|| verdict(&front_only, "bandwidth")).is_err());
    }

    #[test]
    fn program_stays_inside_the_test_envelope() {
        let plan = VerifyPlan::new(5000.0, 200_000.0, 50.0, 1e-3);
        let p = build_program(&plan);
        let mut prev = 0.0;
        for &u in &p.commands_n {
            assert!(u.abs() <= 5000.0);
            assert!((u - prev).abs() <= 800.0 + 1e-9);
            prev = u;
        }
        assert_eq!(p.commands_n.last(), Some(&0.0));
        // The chirp alone stays inside the normal envelope.
        let c = p.segment("chirp").unwrap();
        for w in p.commands_n[c.start..c.end].windows(2) {
            assert!((w[1] - w[0]).abs() <= 200.0);
        }
    }

    #[test]
    fn nominal_rig_passes_every_criterion() {
        let c = verify_against(ActuatorLimits::PAPER);
        assert_eq!(c.len(), 9, "feedback and four criteria per axle: {c:?}");
        for name in CRITERIA {
            assert!(verdict(&c, name), "{name}: {c:?}");
        }
        assert!(
            c.iter().all(|c| c.pass),
            "{}",
            report_text("test", &VerifyPlan::new(5000.0, 200_000.0, 50.0, 1e-3), &c)
        );
        let slew = c.iter().find(|c| c.name == "slew_rate").unwrap();
        assert!((slew.value - 200.0).abs() < 1.0, "{slew:?}");
        let bw = c.iter().find(|c| c.name == "bandwidth").unwrap();
        assert!((bw.value - 50.0).abs() < 3.0, "{bw:?}");
    }

    #[test]
    fn rig_with_double_slew_fails_the_slew_criterion_only() {
        let mut rig = ActuatorLimits::PAPER;
        rig.max_slew_n_per_s = 400_000.0;
        let c = verify_against(rig);
        assert_eq!(c.len(), 9, "{c:?}");
        assert!(!verdict(&c, "slew_rate"));
        let slew = c.iter().find(|c| c.name == "slew_rate").unwrap();
        assert!(slew.value > 350.0, "{slew:?}");
        assert!(verdict(&c, "peak_force") && verdict(&c, "bandwidth") && verdict(&c, "feedback"));
        assert!(verdict(&c, "ramp_tracking"));
    }

    #[test]
    fn slow_rig_fails_bandwidth_and_weak_rig_fails_peak_force() {
        let mut rig = ActuatorLimits::PAPER;
        rig.bandwidth_hz = 20.0;
        assert!(!verdict(&verify_against(rig), "bandwidth"));
        let mut rig = ActuatorLimits::PAPER;
        rig.max_force_n = 4000.0;
        assert!(!verdict(&verify_against(rig), "peak_force"));
    }
}
