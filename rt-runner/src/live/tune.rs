//! The pieces of `--live-tune`: the whitelist of parameters a token holder may write while
//! the bench runs, the check every change goes through, and the lock-free hand-off that
//! takes an accepted set of values to the real-time thread at a cycle boundary.
//!
//! # What may change
//!
//! [`WRITABLE`]: the skyhook-PID gains (each a bumpless change at a cycle boundary, see
//! `controller::Pid::set_gains`), a 0–1 scale on the law's output, and the two actuator
//! limits, which may only be **tightened**. Anything else is refused. A change is applied
//! to a copy of the resolved config and that copy goes through the config file's own
//! validator ([`BenchConfig::validate`]); a refusal answers with the validator's message
//! (naming the key) and changes nothing. The command envelope still clamps everything
//! after the law.
//!
//! # The hand-off
//!
//! [`TuneSlot`] is a sequence lock over a few `f64` bit patterns in atomics: the writer
//! (one thread at a time, off the real-time thread) bumps the sequence to odd, stores the
//! words, and bumps it to even; the reader ([`TuneSlot::take`], on the real-time thread)
//! costs one atomic load per cycle while nothing changed, never blocks and never
//! allocates. A torn read (the sequence moved under it) is retried at the next cycle.

use std::sync::atomic::{AtomicU64, Ordering};

use crate::config::{BenchConfig, ConfigError};

/// Key of the 0–1 scale on the control law's output (not a config-file key: 1 at start).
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

/// The writable values in use, in [`WRITABLE`]'s order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tuning {
    /// `controller.kp`, N·s/m.
    pub kp: f64,
    /// `controller.ki`, N/m.
    pub ki: f64,
    /// `controller.kd`, N·s²/m.
    pub kd: f64,
    /// `live.output_scale`, 0–1: the law's force request is multiplied by it.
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

/// One accepted change, as `/params` records it.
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
/// configured by `cfg`: the key must be [`WRITABLE`], a limit may only be tightened, and
/// the config with the change must pass the config file's validator. Returns the new
/// values and the change.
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
                "is not writable while running: --live-tune can change only {}",
                WRITABLE.join(", ")
            ),
        ));
    };
    let mut words = current.words();
    let old = words[k];
    if !value.is_finite() {
        return Err(ConfigError::new(key, "expected a finite number"));
    }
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
    /// The sequence the real-time thread last applied, and at which cycle.
    applied_seq: AtomicU64,
    applied_cycle: AtomicU64,
}

impl TuneSlot {
    /// Publishes `t`. One writer at a time (the caller serialises writers); returns the
    /// sequence number [`Self::applied`] will report once the loop applied it.
    pub fn publish(&self, t: &Tuning) -> u64 {
        let start = self.seq.load(Ordering::Relaxed);
        self.seq.store(start + 1, Ordering::Relaxed);
        std::sync::atomic::fence(Ordering::Release);
        for (w, v) in self.words.iter().zip(t.words()) {
            w.store(v.to_bits(), Ordering::Relaxed);
        }
        self.seq.store(start + 2, Ordering::Release);
        start + 2
    }

    /// On the real-time thread, once per cycle: the values published since `seen` (which
    /// it updates), or `None` when there is nothing new or a write is under way. No lock,
    /// no allocation.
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
        std::sync::atomic::fence(Ordering::Acquire);
        if self.seq.load(Ordering::Relaxed) != s1 {
            return None;
        }
        *seen = s1;
        Some(Tuning::from_words(w))
    }

    /// On the real-time thread: the values of sequence `seq` took effect at `cycle`.
    #[inline]
    pub fn mark_applied(&self, seq: u64, cycle: u64) {
        self.applied_cycle.store(cycle, Ordering::Relaxed);
        self.applied_seq.store(seq, Ordering::Release);
    }

    /// The last sequence applied and its cycle (`(0, _)`: none yet).
    pub fn applied(&self) -> (u64, u64) {
        let seq = self.applied_seq.load(Ordering::Acquire);
        (seq, self.applied_cycle.load(Ordering::Relaxed))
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
    }

    #[test]
    fn the_config_validator_refuses_what_the_file_could_not_hold() {
        let c = cfg();
        let now = Tuning::of(&c);
        // A negative gain and a zero force limit: tightening, but not a valid config.
        let err = check_change(&c, &now, "controller.kd", -1.0).unwrap_err();
        assert!(err.key.contains("kd"), "{err:?}");
        // (Either the limit's own range or a safety margin that no longer fits under it.)
        let err = check_change(&c, &now, "actuator.max_force_n", 0.0).unwrap_err();
        assert!(
            err.key.starts_with("actuator.") || err.key.starts_with("safety."),
            "{err:?}"
        );
        let err = check_change(&c, &now, OUTPUT_SCALE_KEY, 1.5).unwrap_err();
        assert_eq!(err.key, OUTPUT_SCALE_KEY);
        assert!(check_change(&c, &now, OUTPUT_SCALE_KEY, f64::NAN).is_err());
        assert!(check_change(&c, &now, OUTPUT_SCALE_KEY, 0.5).is_ok());
    }

    #[test]
    fn anything_not_whitelisted_is_refused_naming_the_key() {
        let c = cfg();
        let now = Tuning::of(&c);
        for key in [
            "run.duration_s",
            "safety.ready_cycles",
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
        slot.mark_applied(seq, 1234);
        assert_eq!(slot.applied(), (seq, 1234));
        // The latest publication wins.
        slot.publish(&Tuning { kp: 8.0, ..t });
        slot.publish(&Tuning { kp: 9.0, ..t });
        assert_eq!(slot.take(&mut seen).map(|t| t.kp), Some(9.0));
    }

    #[test]
    fn a_reader_never_sees_a_torn_tuning() {
        use std::sync::Arc;
        let slot = Arc::new(TuneSlot::default());
        let writer = {
            let slot = Arc::clone(&slot);
            std::thread::spawn(move || {
                for i in 1..20_000u32 {
                    let v = f64::from(i);
                    slot.publish(&Tuning::from_words([v; 6]));
                }
            })
        };
        let mut seen = 0;
        let mut taken = 0;
        while !writer.is_finished() || taken == 0 {
            if let Some(t) = slot.take(&mut seen) {
                let w = t.words();
                assert!(w.iter().all(|x| *x == w[0]), "torn read: {w:?}");
                taken += 1;
            }
        }
        writer.join().unwrap();
    }
}
