//! `--live-tune`: the whitelist of parameters a token holder may write while the bench
//! runs, the check every change goes through, and the lock-free hand-off that takes an
//! accepted set of values to the real-time thread at a cycle boundary.
//!
//! # What may change
//!
//! [`WRITABLE`]: the skyhook-PID gains (a bumpless change at a cycle boundary, see
//! `controller::SkyhookPid::set_gains`), a 0–1 scale on a state-feedback law's output
//! (`law = "lqr"`, with or without the observer), and the two actuator limits, which may
//! only be **tightened**. A gain applies only to the law that has it, only to an active
//! controller (a passive one is never enabled from the socket) and only when the law runs
//! inside the runner. Anything else is refused. A change is applied to a copy of the
//! resolved config and that copy goes through the config file's own validator
//! ([`BenchConfig::validate`]); a refusal answers with the validator's message (naming the
//! key) and changes nothing. The command envelope still clamps everything after the law,
//! and a tightened force limit comes down at the slew limit
//! (`controller::CommandEnvelope::tighten`).
//!
//! # The hand-off
//!
//! [`TuneSlot`] is a sequence lock over the six values' bit patterns in atomics: the writer
//! ([`Tuner`], one at a time behind the live view's mutex, never the real-time thread)
//! bumps the sequence to odd, stores the words and bumps it to even; the reader
//! ([`TuneSlot::take`], on the real-time thread at the start of a cycle) costs one atomic
//! load per cycle while nothing changed, never blocks and never allocates. A read torn by
//! a concurrent write is retried at the next cycle. The loop reports what it applied, and
//! at which cycle, through [`TuneSlot::mark_applied`].

use std::sync::atomic::{fence, AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use controller::{ControllerMode, LawTuning};

use crate::config::{BenchConfig, ConfigError, ControlLawKind, Placement};

/// Key of the 0–1 scale on a state-feedback law's output (not a config-file key: 1 at
/// start).
pub const OUTPUT_SCALE_KEY: &str = "live.output_scale";

/// The parameters `--live-tune` makes writable, as the config file names them.
pub const WRITABLE: [&str; 6] = [
    "controller.kp",
    "controller.ki",
    "controller.kd",
    OUTPUT_SCALE_KEY,
    "actuator.max_force_n",
    "actuator.max_slew_n_per_s",
];

/// Of [`WRITABLE`], the safety limits: a change may only lower them.
const TIGHTEN_ONLY: [&str; 2] = ["actuator.max_force_n", "actuator.max_slew_n_per_s"];

/// Of [`WRITABLE`], the skyhook-PID's gains.
const GAINS: [&str; 3] = ["controller.kp", "controller.ki", "controller.kd"];

/// The shortest time between two set requests the tuner answers: a client that floods
/// is refused rather than queued, so it cannot fill the log's hand-off.
pub const MIN_REQUEST_INTERVAL: Duration = Duration::from_millis(50);

/// How long an accepted change may take to reach the loop before the answer goes out
/// (the loop takes it at its next cycle; only a run that is ending misses it).
const APPLY_WAIT: Duration = Duration::from_millis(250);

/// The writable values in use, in [`WRITABLE`]'s order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tuning {
    /// `controller.kp`, N/(m/s).
    pub kp: f64,
    /// `controller.ki`, N/m.
    pub ki: f64,
    /// `controller.kd`, N·s²/m.
    pub kd: f64,
    /// `live.output_scale`, 0–1: a state-feedback law's force request is multiplied by it.
    pub output_scale: f64,
    /// `actuator.max_force_n`, N.
    pub max_force_n: f64,
    /// `actuator.max_slew_n_per_s`, N/s.
    pub max_slew_n_per_s: f64,
}

impl Tuning {
    /// The values of `cfg`, with the output scale at 1.
    pub fn of(cfg: &BenchConfig) -> Tuning {
        Tuning {
            kp: cfg.controller.kp,
            ki: cfg.controller.ki,
            kd: cfg.controller.kd,
            output_scale: 1.0,
            max_force_n: cfg.actuator.max_force_n,
            max_slew_n_per_s: cfg.actuator.max_slew_n_per_s,
        }
    }

    fn words(&self) -> [f64; 6] {
        [
            self.kp,
            self.ki,
            self.kd,
            self.output_scale,
            self.max_force_n,
            self.max_slew_n_per_s,
        ]
    }

    fn from_words(w: [f64; 6]) -> Tuning {
        Tuning {
            kp: w[0],
            ki: w[1],
            kd: w[2],
            output_scale: w[3],
            max_force_n: w[4],
            max_slew_n_per_s: w[5],
        }
    }

    /// The value of a [`WRITABLE`] key.
    pub fn get(&self, key: &str) -> Option<f64> {
        let k = WRITABLE.iter().position(|w| *w == key)?;
        Some(self.words()[k])
    }

    /// What the control law takes of these values.
    pub fn law(&self) -> LawTuning {
        LawTuning {
            kp: self.kp,
            ki: self.ki,
            kd: self.kd,
            output_scale: self.output_scale,
        }
    }

    /// `cfg` with these values (the output scale is not a config key).
    fn applied_to(&self, cfg: &BenchConfig) -> BenchConfig {
        let mut c = cfg.clone();
        c.controller.kp = self.kp;
        c.controller.ki = self.ki;
        c.controller.kd = self.kd;
        c.actuator.max_force_n = self.max_force_n;
        c.actuator.max_slew_n_per_s = self.max_slew_n_per_s;
        c
    }
}

/// Why `key` does not apply to the law of `cfg`, if it does not.
fn law_refusal(cfg: &BenchConfig, key: &str) -> Option<String> {
    let gain = GAINS.contains(&key);
    if !gain && key != OUTPUT_SCALE_KEY {
        return None;
    }
    if cfg.controller.mode == ControllerMode::Passive {
        return Some(
            "applies to an active controller; this run's is passive, and nothing received over the live socket enables it".into(),
        );
    }
    if cfg.run.controller != Placement::InProcess {
        return Some(
            "cannot change while running: the control law runs outside the runner (run.controller is not in-process)".into(),
        );
    }
    let law = cfg.controller.law;
    match (gain, law) {
        (true, ControlLawKind::SkyhookPid) | (false, ControlLawKind::Lqr) => None,
        (true, _) => Some(format!(
            "applies to the skyhook-PID; this run's law is {} (its output scale is {OUTPUT_SCALE_KEY})",
            law.name()
        )),
        (false, _) => Some(format!(
            "applies to a state-feedback law (lqr); this run's law is {} (its gains are controller.kp, controller.ki, controller.kd)",
            law.name()
        )),
    }
}

/// One accepted change.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamChange {
    /// The [`WRITABLE`] key.
    pub key: String,
    /// The value before.
    pub old: f64,
    /// The value after.
    pub new: f64,
}

/// Checks a request to set `key` to `value` while `current` is in use, for the run
/// configured by `cfg`: the key must be [`WRITABLE`] and apply to the run's law, a limit
/// may only be tightened, and the config with the change must pass the config file's
/// validator. Returns the new values and the change.
///
/// # Errors
/// A [`ConfigError`] naming `key` and what was expected; nothing changes.
pub fn check_change(
    cfg: &BenchConfig,
    current: &Tuning,
    key: &str,
    value: f64,
) -> Result<(Tuning, ParamChange), ConfigError> {
    let Some(k) = WRITABLE.iter().position(|w| *w == key) else {
        return Err(ConfigError::new(
            key,
            format!(
                "is not writable while running (--live-tune: controller.kp/ki/kd, {OUTPUT_SCALE_KEY}, actuator.max_force_n/max_slew_n_per_s)"
            ),
        ));
    };
    if !value.is_finite() {
        return Err(ConfigError::new(key, "expected a finite number"));
    }
    if let Some(why) = law_refusal(cfg, key) {
        return Err(ConfigError::new(key, why));
    }
    let mut words = current.words();
    let old = words[k];
    if TIGHTEN_ONLY.contains(&key) && value > old {
        return Err(ConfigError::new(
            key,
            format!(
                "= {value}: a safety limit may only be tightened while running (in use: {old})"
            ),
        ));
    }
    if key == OUTPUT_SCALE_KEY && !(0.0..=1.0).contains(&value) {
        return Err(ConfigError::new(key, format!("= {value}: expected 0 to 1")));
    }
    words[k] = value;
    let next = Tuning::from_words(words);
    next.applied_to(cfg).validate()?;
    Ok((
        next,
        ParamChange {
            key: key.to_owned(),
            old,
            new: value,
        },
    ))
}

/// The single-slot, lock-free hand-off of a [`Tuning`] to the real-time thread. See the
/// [module docs](self).
#[derive(Debug, Default)]
pub struct TuneSlot {
    /// Even: the words are consistent; odd: a write is under way.
    seq: AtomicU64,
    words: [AtomicU64; 6],
    /// The sequence the real-time thread last applied, at which cycle, and whether
    /// every part of it took.
    applied_seq: AtomicU64,
    applied_cycle: AtomicU64,
    applied_ok: AtomicBool,
}

impl TuneSlot {
    /// Publishes `t`. One writer at a time (the caller serialises writers); returns the
    /// sequence number [`Self::applied`] reports once the loop applied it.
    pub fn publish(&self, t: &Tuning) -> u64 {
        let start = self.seq.load(Ordering::Relaxed);
        self.seq.store(start + 1, Ordering::Relaxed);
        // The odd sequence is visible before any word changes.
        fence(Ordering::Release);
        for (w, v) in self.words.iter().zip(t.words()) {
            w.store(v.to_bits(), Ordering::Relaxed);
        }
        self.seq.store(start + 2, Ordering::Release);
        start + 2
    }

    /// On the real-time thread, once per cycle: the values published since `seen` (which
    /// it updates), or `None` when there is nothing new or a write is under way. No lock,
    /// no allocation, no syscall.
    #[inline]
    pub fn take(&self, seen: &mut u64) -> Option<Tuning> {
        let s1 = self.seq.load(Ordering::Acquire);
        if s1 == *seen || !s1.is_multiple_of(2) {
            return None;
        }
        let mut w = [0.0; 6];
        for (out, a) in w.iter_mut().zip(&self.words) {
            *out = f64::from_bits(a.load(Ordering::Relaxed));
        }
        // The words are read before the sequence is read again.
        fence(Ordering::Acquire);
        if self.seq.load(Ordering::Relaxed) != s1 {
            return None;
        }
        *seen = s1;
        Some(Tuning::from_words(w))
    }

    /// On the real-time thread: the values of sequence `seq` took effect from `cycle`
    /// (`ok`: every part of them; otherwise the loop kept what it had for the rest).
    #[inline]
    pub fn mark_applied(&self, seq: u64, cycle: u64, ok: bool) {
        self.applied_cycle.store(cycle, Ordering::Relaxed);
        self.applied_ok.store(ok, Ordering::Relaxed);
        self.applied_seq.store(seq, Ordering::Release);
    }

    /// The last sequence applied, its cycle and whether it all took (`(0, _, _)`: none
    /// yet).
    pub fn applied(&self) -> (u64, u64, bool) {
        let seq = self.applied_seq.load(Ordering::Acquire);
        (
            seq,
            self.applied_cycle.load(Ordering::Relaxed),
            self.applied_ok.load(Ordering::Relaxed),
        )
    }
}

/// The loop's side of the hand-off: the slot, the last sequence taken and the values in
/// use, so that only what changed is applied.
#[derive(Debug)]
pub struct TuneReader {
    slot: Arc<TuneSlot>,
    seen: u64,
    in_use: Tuning,
}

impl TuneReader {
    /// A reader of `slot` for a run configured by `cfg`.
    pub fn new(slot: Arc<TuneSlot>, cfg: &BenchConfig) -> Self {
        TuneReader {
            slot,
            seen: 0,
            in_use: Tuning::of(cfg),
        }
    }

    /// At the start of a cycle: hands a new publication to `apply_law` (when the law's
    /// values changed) and `apply_limits` (force and slew limit, when they changed), each
    /// given `on` and returning whether it took, and reports the result for `cycle`. No
    /// allocation.
    #[inline]
    pub fn poll<T>(
        &mut self,
        cycle: u64,
        on: &mut T,
        apply_law: impl FnOnce(&mut T, &LawTuning) -> bool,
        apply_limits: impl FnOnce(&mut T, f64, f64) -> bool,
    ) {
        let Some(t) = self.slot.take(&mut self.seen) else {
            return;
        };
        let mut ok = true;
        if t.law() != self.in_use.law() {
            if apply_law(on, &t.law()) {
                self.in_use.kp = t.kp;
                self.in_use.ki = t.ki;
                self.in_use.kd = t.kd;
                self.in_use.output_scale = t.output_scale;
            } else {
                ok = false;
            }
        }
        if (t.max_force_n, t.max_slew_n_per_s)
            != (self.in_use.max_force_n, self.in_use.max_slew_n_per_s)
        {
            if apply_limits(on, t.max_force_n, t.max_slew_n_per_s) {
                self.in_use.max_force_n = t.max_force_n;
                self.in_use.max_slew_n_per_s = t.max_slew_n_per_s;
            } else {
                ok = false;
            }
        }
        self.slot.mark_applied(self.seen, cycle, ok);
    }
}

/// The socket side of `--live-tune`: the run's config, the values in use and the slot.
/// One per live view, behind its mutex (which makes it the slot's one writer).
#[derive(Debug)]
pub struct Tuner {
    cfg: BenchConfig,
    current: Tuning,
    slot: Arc<TuneSlot>,
    last_request: Option<Instant>,
}

/// What became of an accepted set request.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Applied {
    /// The value before.
    pub old: f64,
    /// The cycle it took effect from; `None` if the loop had not taken it within
    /// [`APPLY_WAIT`] (the run was ending).
    pub cycle: Option<u64>,
}

impl Tuner {
    /// A tuner for the run configured by `cfg`, publishing to `slot`.
    pub fn new(cfg: &BenchConfig, slot: Arc<TuneSlot>) -> Self {
        Tuner {
            cfg: cfg.clone(),
            current: Tuning::of(cfg),
            slot,
            last_request: None,
        }
    }

    /// The values in use (as last accepted).
    pub fn current(&self) -> Tuning {
        self.current
    }

    /// Refuses a request that comes sooner than [`MIN_REQUEST_INTERVAL`] after the
    /// previous one; call once per set request (which may name several parameters).
    ///
    /// # Errors
    /// A message for the client; nothing changes.
    pub fn admit(&mut self, now: Instant) -> Result<(), String> {
        if let Some(t) = self.last_request {
            if now.duration_since(t) < MIN_REQUEST_INTERVAL {
                return Err(format!(
                    "refused: set requests come faster than one per {} ms",
                    MIN_REQUEST_INTERVAL.as_millis()
                ));
            }
        }
        self.last_request = Some(now);
        Ok(())
    }

    /// Checks `key = value` ([`check_change`]), publishes it and waits (at most
    /// [`APPLY_WAIT`]) for the loop to take it.
    ///
    /// # Errors
    /// The validator's [`ConfigError`], or the loop's refusal; nothing changes.
    pub fn set(&mut self, key: &str, value: f64) -> Result<Applied, ConfigError> {
        let (next, change) = check_change(&self.cfg, &self.current, key, value)?;
        let seq = self.slot.publish(&next);
        let t0 = Instant::now();
        let cycle = loop {
            let (applied, cycle, ok) = self.slot.applied();
            if applied >= seq {
                if !ok {
                    // Put the loop back on the values it kept.
                    self.slot.publish(&self.current);
                    return Err(ConfigError::new(
                        key,
                        "the loop could not apply it; nothing changed",
                    ));
                }
                break Some(cycle);
            }
            if t0.elapsed() > APPLY_WAIT {
                break None;
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        self.current = next;
        Ok(Applied {
            old: change.old,
            cycle,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> BenchConfig {
        BenchConfig::paper_default()
    }

    #[test]
    fn a_gain_change_passes_and_reports_old_and_new() {
        let c = cfg();
        let now = Tuning::of(&c);
        let (next, change) = check_change(&c, &now, "controller.kp", 900.0).unwrap();
        assert_eq!(next.kp, 900.0);
        assert_eq!(change.old, c.controller.kp);
        assert_eq!(change.new, 900.0);
        assert_eq!(Tuning { kp: now.kp, ..next }, now, "nothing else moved");
    }

    #[test]
    fn loosening_a_limit_is_refused_and_tightening_is_not() {
        let c = cfg();
        let now = Tuning::of(&c);
        let up = c.actuator.max_force_n + 1.0;
        let err = check_change(&c, &now, "actuator.max_force_n", up).unwrap_err();
        assert_eq!(err.key, "actuator.max_force_n");
        assert!(err.message.contains("only be tightened"), "{}", err.message);
        let err = check_change(&c, &now, "actuator.max_slew_n_per_s", 1e12).unwrap_err();
        assert_eq!(err.key, "actuator.max_slew_n_per_s");
        let down = c.actuator.max_force_n * 0.8;
        let (next, _) = check_change(&c, &now, "actuator.max_force_n", down).unwrap();
        assert_eq!(next.max_force_n, down);
        // Once tightened, the old value is a loosening.
        let err = check_change(&c, &next, "actuator.max_force_n", down + 1.0).unwrap_err();
        assert!(err.message.contains("only be tightened"), "{}", err.message);
    }

    #[test]
    fn the_config_validator_refuses_what_the_file_could_not_hold() {
        let c = cfg();
        let now = Tuning::of(&c);
        // A negative gain: the validator's own message for the key.
        let mut file = c.clone();
        file.controller.kd = -1.0;
        let from_file = file.validate().unwrap_err();
        let err = check_change(&c, &now, "controller.kd", -1.0).unwrap_err();
        assert_eq!(
            (err.key.as_str(), err.message.as_str()),
            (from_file.key.as_str(), from_file.message.as_str())
        );
        // A zero force limit tightens, but no config could hold it.
        let err = check_change(&c, &now, "actuator.max_force_n", 0.0).unwrap_err();
        assert!(
            err.key.starts_with("actuator.") || err.key.starts_with("safety."),
            "{err:?}"
        );
        assert!(check_change(&c, &now, "controller.kp", f64::NAN).is_err());
    }

    #[test]
    fn a_key_applies_only_to_the_law_that_has_it() {
        let c = cfg();
        let now = Tuning::of(&c);
        let err = check_change(&c, &now, OUTPUT_SCALE_KEY, 0.5).unwrap_err();
        assert!(err.message.contains("skyhook_pid"), "{}", err.message);
        let mut lqr = cfg();
        lqr.controller.law = ControlLawKind::Lqr;
        let err = check_change(&lqr, &now, "controller.kp", 900.0).unwrap_err();
        assert!(err.message.contains("lqr"), "{}", err.message);
        assert!(check_change(&lqr, &now, OUTPUT_SCALE_KEY, 1.5).is_err());
        let (next, _) = check_change(&lqr, &now, OUTPUT_SCALE_KEY, 0.5).unwrap();
        assert_eq!(next.output_scale, 0.5);
        let mut passive = cfg();
        passive.controller.mode = ControllerMode::Passive;
        let err = check_change(&passive, &now, "controller.kp", 900.0).unwrap_err();
        assert!(err.message.contains("passive"), "{}", err.message);
        let mut remote = cfg();
        remote.run.controller = Placement::Can;
        let err = check_change(&remote, &now, "controller.ki", 1.0).unwrap_err();
        assert!(
            err.message.contains("outside the runner"),
            "{}",
            err.message
        );
        // The limits are the runner's own envelope: tightened whatever the law.
        assert!(check_change(&remote, &now, "actuator.max_force_n", 4000.0).is_ok());
    }

    #[test]
    fn anything_not_whitelisted_is_refused_naming_the_key() {
        let c = cfg();
        let now = Tuning::of(&c);
        for key in [
            "run.duration_s",
            "safety.ready_cycles",
            "config.controller.kp",
            "controller.mode",
            "",
        ] {
            let err = check_change(&c, &now, key, 1.0).unwrap_err();
            assert_eq!(err.key, key);
            assert!(err.message.contains("not writable"), "{}", err.message);
        }
    }

    #[test]
    fn the_slot_hands_over_each_publication_once() {
        let slot = TuneSlot::default();
        let mut seen = 0;
        assert_eq!(slot.take(&mut seen), None, "nothing published yet");
        let t = Tuning::of(&cfg());
        let seq = slot.publish(&Tuning { kp: 7.0, ..t });
        assert_eq!(slot.take(&mut seen).map(|t| t.kp), Some(7.0));
        assert_eq!(seen, seq);
        assert_eq!(slot.take(&mut seen), None, "taken once");
        slot.mark_applied(seq, 1234, true);
        assert_eq!(slot.applied(), (seq, 1234, true));
        // The latest publication wins.
        slot.publish(&Tuning { kp: 8.0, ..t });
        slot.publish(&Tuning { kp: 9.0, ..t });
        assert_eq!(slot.take(&mut seen).map(|t| t.kp), Some(9.0));
    }

    #[test]
    fn the_reader_applies_only_what_changed_and_reports_it() {
        let c = cfg();
        let slot = Arc::new(TuneSlot::default());
        let mut reader = TuneReader::new(Arc::clone(&slot), &c);
        let t = Tuning::of(&c);
        let never = |_: &mut _, _: &LawTuning| -> bool { panic!("the law did not change") };
        let seq = slot.publish(&Tuning {
            max_force_n: 4000.0,
            ..t
        });
        let mut limits = None;
        reader.poll(17, &mut limits, never, |l, f, s| {
            *l = Some((f, s));
            true
        });
        assert_eq!(limits, Some((4000.0, t.max_slew_n_per_s)));
        assert_eq!(slot.applied(), (seq, 17, true));
        // A law the loop cannot change (it runs elsewhere) is reported, not retried.
        let seq = slot.publish(&Tuning {
            max_force_n: 4000.0,
            kp: 1.0,
            ..t
        });
        let no_limits = |_: &mut _, _, _| -> bool { panic!("the limits did not change") };
        reader.poll(18, &mut (), |_, _| false, no_limits);
        assert_eq!(slot.applied(), (seq, 18, false));
        reader.poll(
            19,
            &mut (),
            |_, _| panic!("nothing new"),
            |_, _, _| panic!("nothing new"),
        );
    }

    #[test]
    fn a_reader_never_sees_a_torn_tuning() {
        let slot = Arc::new(TuneSlot::default());
        let writer = {
            let slot = Arc::clone(&slot);
            std::thread::spawn(move || {
                for i in 1..200_000u32 {
                    let v = f64::from(i);
                    slot.publish(&Tuning::from_words([v, v, v, v, -v, v * 2.0]));
                }
            })
        };
        let mut seen = 0;
        let mut taken = 0u64;
        let mut last = 0.0;
        while !writer.is_finished() || taken == 0 {
            if let Some(t) = slot.take(&mut seen) {
                let w = t.words();
                assert!(
                    w[..4].iter().all(|x| *x == w[0]) && w[4] == -w[0] && w[5] == 2.0 * w[0],
                    "torn read: {w:?}"
                );
                assert!(w[0] > last, "a publication went backwards");
                last = w[0];
                taken += 1;
            }
        }
        writer.join().unwrap();
    }

    #[test]
    fn the_tuner_waits_for_the_loop_and_records_the_cycle() {
        let c = cfg();
        let slot = Arc::new(TuneSlot::default());
        let mut tuner = Tuner::new(&c, Arc::clone(&slot));
        let stop = Arc::new(AtomicBool::new(false));
        let lp = {
            let (slot, stop, c) = (Arc::clone(&slot), Arc::clone(&stop), c.clone());
            std::thread::spawn(move || {
                let mut reader = TuneReader::new(slot, &c);
                let mut cycle = 0;
                let mut kp = c.controller.kp;
                while !stop.load(Ordering::Relaxed) {
                    let law = |kp: &mut f64, l: &LawTuning| {
                        *kp = l.kp;
                        true
                    };
                    reader.poll(cycle, &mut kp, law, |_, _, _| true);
                    cycle += 1;
                    std::thread::sleep(Duration::from_micros(200));
                }
                kp
            })
        };
        let a = tuner.set("controller.kp", 900.0).unwrap();
        assert_eq!(a.old, c.controller.kp);
        assert!(a.cycle.is_some(), "taken by the loop");
        assert_eq!(tuner.current().kp, 900.0);
        let err = tuner.set("actuator.max_force_n", 1e9).unwrap_err();
        assert!(err.message.contains("only be tightened"));
        assert_eq!(tuner.current().max_force_n, c.actuator.max_force_n);
        stop.store(true, Ordering::Relaxed);
        assert_eq!(lp.join().unwrap(), 900.0, "the loop took the gain");
        // No loop: the change stands, its cycle unknown.
        let a = tuner.set("controller.kp", 800.0).unwrap();
        assert_eq!(a.cycle, None);
        // Floods are refused.
        let t0 = Instant::now();
        assert!(tuner.admit(t0).is_ok());
        assert!(tuner.admit(t0 + Duration::from_millis(10)).is_err());
        assert!(tuner.admit(t0 + MIN_REQUEST_INTERVAL * 2).is_ok());
    }
}
