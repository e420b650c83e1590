//! What a study may ask for, checked before anything runs: every `[study]` key in its
//! range, the case count by checked arithmetic, and the budget of one invocation
//! (memory and CPU time, refused above the caps unless `--force`). And the proof
//! `study merge` makes: every case id exactly once, in its own shard, with the factor
//! values the study file generates for it.

use super::{err, Design, Row, Study, StudyError, StudyFile};
use crate::config::{shown, BenchConfig};

/// Most cases a study may have: 10^9. Case ids are drawn into per-case random streams
/// and written into every row, and `study merge` keeps every row (a few hundred bytes
/// each) and one bit per case in memory; beyond this nothing can merge the study.
pub const MAX_STUDY_CASES: usize = 1_000_000_000;

/// Most levels of one factorial `range` (`steps`): 10^6, the levels are kept in memory
/// (8 bytes each); a design of experiments has a handful.
pub const MAX_FACTOR_STEPS: usize = 1_000_000;

/// The range of `horizon_s` (and of the base's `run.duration_s` standing in for it), s:
/// at least one period, at most 10^5 s, as `matrix.horizon_s`.
pub const MAX_HORIZON_S: f64 = 1e5;

/// Memory one invocation of `study` (a shard, or the whole study) may take without
/// `--force`: 4 GiB.
pub const MEMORY_CAP_BYTES: u64 = 4 << 30;

/// CPU time one invocation may take without `--force`: 24 core-hours (a day on one core,
/// an hour on 24).
pub const CPU_CAP_S: f64 = 24.0 * 3600.0;

/// The cost of one simulated cycle of one case in the estimate, ns: the slowest lean
/// cycle measured (the scalar skyhook-PID on RK4, 124.2 ns, BENCHMARKS.md), rounded up.
/// The batched cycle is 2–3× cheaper, so the estimate errs on the safe side.
pub const NS_PER_CASE_CYCLE: f64 = 125.0;

/// Bytes a kept row takes besides its numbers: the `Row` (case, three `Vec`s and the
/// status `String`, 104 bytes), four heap blocks' allocator overhead and a short status.
const ROW_OVERHEAD_BYTES: u64 = 104 + 4 * 16 + 16;

/// Most bytes one line of a shard may have, for the read bound of `study merge`: a row
/// is at most a few dozen numbers of 24 characters and a one-line status (an `invalid:`
/// reason, a few hundred characters).
pub const MAX_SHARD_ROW_BYTES: u64 = 8 << 10;

/// The keys of the file on their own: `samples`, `horizon_s` when given, `metrics`, and
/// that no factor key is given twice (the CSV would record a value that was never
/// simulated: the later one overwrites the earlier in the case's config).
pub(super) fn check_file(file: &StudyFile) -> Result<(), StudyError> {
    if let Some(m) = &file.metrics {
        if m.is_empty() {
            return Err(err(
                "metrics",
                "is empty: expected at least `rms_acc_mps2` (or leave `metrics` out for all)",
            ));
        }
        if m[0] != "rms_acc_mps2" {
            return Err(err(
                "metrics",
                format!(
                    "starts with `{}`: expected `rms_acc_mps2` first (the improvement and the share of cases active beats passive are of it)",
                    m[0]
                ),
            ));
        }
        for (j, name) in m.iter().enumerate() {
            if let Some(i) = m[..j].iter().position(|x| x == name) {
                return Err(err(
                    "metrics",
                    format!("`{name}` is there twice (metrics[{i}] and metrics[{j}])"),
                ));
            }
        }
    }
    for (j, f) in file.factors.iter().enumerate() {
        if let Some(i) = file.factors[..j].iter().position(|g| g.key == f.key) {
            return Err(err(
                &format!("factor[{j}] ({})", f.key),
                format!("the same key as factor[{i}]: each key may be varied by one factor only"),
            ));
        }
    }
    Ok(())
}

/// The number of cases `samples` asks for (0 for a full factorial, which has none).
pub(super) fn samples(file: &StudyFile) -> Result<usize, StudyError> {
    match (file.design, file.samples) {
        (Design::FullFactorial, Some(_)) => Err(err(
            "samples",
            "a full factorial has as many cases as level combinations; remove `samples`",
        )),
        (Design::FullFactorial, None) => Ok(0),
        (_, Some(n)) if (1..=MAX_STUDY_CASES).contains(&n) => Ok(n),
        (_, Some(n)) => Err(err(
            "samples",
            format!("= {n}: expected 1 to {MAX_STUDY_CASES} cases"),
        )),
        (_, None) => Err(err(
            "samples",
            "latin_hypercube and monte_carlo need `samples` ≥ 1",
        )),
    }
}

/// The cases of a full factorial: the product of the level counts, checked (a product
/// that wraps would be "0 cases").
pub(super) fn factorial_cases(levels: &[Vec<f64>]) -> Result<usize, StudyError> {
    let counts: Vec<String> = levels.iter().map(|l| l.len().to_string()).collect();
    levels
        .iter()
        .try_fold(1usize, |n, l| n.checked_mul(l.len()))
        .filter(|n| *n <= MAX_STUDY_CASES)
        .ok_or_else(|| {
            err(
                "factor",
                format!(
                    "the full factorial of {} levels has more than {MAX_STUDY_CASES} cases",
                    counts.join(" × ")
                ),
            )
        })
}

/// The horizon of every case: `horizon_s`, else the base's `run.duration_s`; from one
/// period of the base config to [`MAX_HORIZON_S`].
pub(super) fn horizon(file: &StudyFile, base: &BenchConfig) -> Result<f64, StudyError> {
    let (h, whence) = match file.horizon_s {
        Some(h) => (h, ""),
        None => (
            base.run.duration_s,
            " (the base config's run.duration_s, as `horizon_s` is not set)",
        ),
    };
    let dt_s = base.dt_s();
    if h.is_finite() && h >= dt_s && h <= MAX_HORIZON_S {
        return Ok(h);
    }
    Err(err(
        "horizon_s",
        format!(
            "= {}{whence}: expected a horizon in seconds from one period ({} s) to {}",
            shown(h),
            shown(dt_s),
            shown(MAX_HORIZON_S)
        ),
    ))
}

/// What one invocation of `study` is estimated to take (see [`Study::budget`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Budget {
    /// Cases it runs.
    pub cases: usize,
    /// Simulated cycles per run (the horizon over the base config's period).
    pub cycles_per_run: f64,
    /// Peak memory, bytes.
    pub memory_bytes: u64,
    /// CPU time, s (over all threads).
    pub cpu_s: f64,
}

impl Study {
    /// The estimate for running `cases` of this study: CPU time = cases × 2 runs
    /// (passive and active) × horizon / period cycles × [`NS_PER_CASE_CYCLE`]; memory =
    /// the rows kept (twice at the end, gathered per task and then in case order; each
    /// 184 bytes + 8 bytes per number) and a Latin hypercube's permutations
    /// (8 bytes per case and factor). A factor that changes `run.period_us` changes the
    /// real cost; the base config's period is the one estimated.
    pub fn budget(&self, cases: usize) -> Budget {
        let numbers = (self.file.factors.len() + 2 * self.metrics.len()) as u64;
        let row_bytes = ROW_OVERHEAD_BYTES + 8 * numbers;
        let perm_bytes = if self.file.design == Design::LatinHypercube {
            8 * (self.cases as u64) * self.file.factors.len() as u64
        } else {
            0
        };
        let cycles_per_run = (self.horizon_s / self.base.dt_s()).ceil();
        Budget {
            cases,
            cycles_per_run,
            memory_bytes: (2 * row_bytes).saturating_mul(cases as u64) + perm_bytes,
            cpu_s: cases as f64 * 2.0 * cycles_per_run * NS_PER_CASE_CYCLE * 1e-9,
        }
    }

    /// [`Self::budget`] of `cases`, refused above [`MEMORY_CAP_BYTES`] or [`CPU_CAP_S`]
    /// unless `force`; the message shows the estimate and how it was made.
    pub fn check_budget(&self, cases: usize, force: bool) -> Result<Budget, StudyError> {
        let b = self.budget(cases);
        let gib = |bytes: u64| bytes as f64 / f64::from(1u32 << 30);
        let over_memory = b.memory_bytes > MEMORY_CAP_BYTES;
        let over_time = b.cpu_s > CPU_CAP_S;
        if force || !(over_memory || over_time) {
            return Ok(b);
        }
        let what = if over_memory {
            format!(
                "an estimated {:.1} GiB of memory (cap {:.0} GiB: {cases} rows of {} numbers kept)",
                gib(b.memory_bytes),
                gib(MEMORY_CAP_BYTES),
                self.file.factors.len() + 2 * self.metrics.len()
            )
        } else {
            format!(
                "an estimated {:.1} core-hours (cap {:.0}: {cases} cases × 2 runs × {} cycles × {NS_PER_CASE_CYCLE} ns)",
                b.cpu_s / 3600.0,
                CPU_CAP_S / 3600.0,
                b.cycles_per_run
            )
        };
        Err(StudyError::Budget(format!(
            "this run of {cases} cases would take {what}; split it with --shard K/N, shorten `horizon_s`, lower `samples`, or pass --force"
        )))
    }

    /// Checks the rows of shard `k` of `n` (read from `shard`, for the messages) against
    /// the study, marking their cases in `seen`: each case id is one of the study's, of
    /// this shard, not seen before, and its factor values are the ones the study gives
    /// that case, bit for bit; then every case of the shard is there.
    pub fn check_shard_rows(
        &self,
        shard: &str,
        k: usize,
        n: usize,
        rows: &[Row],
        seen: &mut CaseSet,
    ) -> Result<(), StudyError> {
        let keys = self.factor_keys();
        for r in rows {
            let bad = |msg: String| StudyError::Merge(format!("{shard}: case {}: {msg}", r.case));
            if r.case >= self.cases {
                return Err(bad(format!(
                    "not a case of the study (it has {}, ids 0 to {})",
                    self.cases,
                    self.cases.saturating_sub(1)
                )));
            }
            if r.case % n != k {
                return Err(bad(format!(
                    "belongs to shard {}/{n}, not to this shard {k}/{n} (rows copied from another shard?)",
                    r.case % n
                )));
            }
            let want = self.case_values(r.case);
            if let Some(j) = (0..want.len()).find(|&j| r.values[j].to_bits() != want[j].to_bits()) {
                return Err(bad(format!(
                    "column `{}` = {}, but the study gives this case {} (an edited row or case id?)",
                    keys[j],
                    shown(r.values[j]),
                    shown(want[j])
                )));
            }
            if !seen.insert(r.case) {
                return Err(bad("is there twice".into()));
            }
        }
        if let Some(missing) = self.shard_cases(k, n).find(|&i| !seen.contains(i)) {
            return Err(StudyError::Merge(format!(
                "{shard}: case {missing} is missing ({} of the shard's {} cases are there; an interrupted task? re-run it with --shard {k}/{n})",
                rows.len(),
                self.shard_len(k, n)
            )));
        }
        Ok(())
    }
}

/// A set of case ids, one bit each (125 MB at [`MAX_STUDY_CASES`]).
#[derive(Debug, Clone)]
pub struct CaseSet {
    words: Vec<u64>,
}

impl CaseSet {
    /// An empty set for the ids below `cases`.
    pub fn new(cases: usize) -> Self {
        Self {
            words: vec![0; cases.div_ceil(64)],
        }
    }

    /// Adds `id` (below the `cases` given to [`Self::new`]); false if it was there.
    pub fn insert(&mut self, id: usize) -> bool {
        let (w, bit) = (id / 64, 1u64 << (id % 64));
        let fresh = self.words[w] & bit == 0;
        self.words[w] |= bit;
        fresh
    }

    /// Whether `id` is in the set.
    pub fn contains(&self, id: usize) -> bool {
        self.words
            .get(id / 64)
            .is_some_and(|w| w & (1u64 << (id % 64)) != 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A product that wraps (65536^4 = 2^64 is 0 in u64) or exceeds the cap is refused;
    /// one at the cap is not.
    #[test]
    fn the_factorial_case_count_never_wraps() {
        let levels = |n: usize, k: usize| vec![vec![0.0; n]; k];
        let e = factorial_cases(&levels(65_536, 4)).unwrap_err();
        assert!(
            e.to_string()
                .contains("65536 × 65536 × 65536 × 65536 levels has more than"),
            "{e}"
        );
        assert!(factorial_cases(&levels(1000, 4)).is_err());
        assert_eq!(factorial_cases(&levels(1000, 3)).unwrap(), MAX_STUDY_CASES);
        assert_eq!(factorial_cases(&levels(3, 2)).unwrap(), 9);
    }

    #[test]
    fn a_case_set_holds_each_id_once() {
        let mut s = CaseSet::new(130);
        for id in [0, 63, 64, 129] {
            assert!(!s.contains(id));
            assert!(s.insert(id), "{id}");
            assert!(!s.insert(id), "{id} twice");
            assert!(s.contains(id));
        }
        assert!(!s.contains(1) && !s.contains(128) && !s.contains(1 << 20));
    }
}
