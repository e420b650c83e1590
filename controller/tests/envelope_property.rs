//! Property test of the command envelope: 10^6 random request sequences, each against
//! its own randomly sized envelope, mixing wild requests (NaN, ±inf, ±1e300, ±f64::MAX,
//! subnormals, values at and beyond the limits) with safe-state ramps that either run
//! to the end or are interrupted by new requests.
//!
//! Properties, for every command the envelope returns:
//! - |F| ≤ max_force_n, exactly;
//! - |F_k − F_{k−1}| ≤ max_step_n, up to one rounding of the addition;
//! - a safe-state ramp never moves away from zero or across it, reaches exactly 0 within
//!   ⌈|F|/step⌉ + 1 cycles, reports done only at 0 and stays there.
//!
//! A seeded xorshift instead of proptest: it needs no dependency, the failure message
//! names the sequence, and 10^6 sequences run in about a second.

use controller::CommandEnvelope;

const SEQUENCES: u64 = 1_000_000;
const SEED: u64 = 0x9E37_79B9_7F4A_7C15;

struct XorShift(u64);

impl XorShift {
    fn next(&mut self) -> u64 {
        // xorshift64*
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }

    /// Log-uniform in [lo, hi).
    fn log_uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo * libm::pow(hi / lo, self.unit())
    }
}

fn request(rng: &mut XorShift, max_force_n: f64, last_n: f64) -> f64 {
    let sign = if rng.next() & 1 == 0 { 1.0 } else { -1.0 };
    match rng.below(16) {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => f64::NEG_INFINITY,
        3 => sign * 1e300,
        4 => sign * f64::MAX,
        5 => sign * f64::MIN_POSITIVE * rng.unit(), // subnormal or zero
        6 => 0.0,
        7 => -0.0,
        8 => sign * max_force_n,
        9 => sign * max_force_n * (1.0 + 1e-15),
        10 => last_n,
        11 => last_n + sign * max_force_n * 1e-3 * rng.unit(),
        _ => (rng.unit() - 0.5) * 6.0 * max_force_n,
    }
}

/// Asserts the force and slew bounds for one command after `prev_n`.
fn check(env: &CommandEnvelope, prev_n: [f64; 2], cmd_n: [f64; 2], seq: u64) {
    let max_force_n = env.max_force_n();
    let step_n = env.max_step_n();
    for i in 0..2 {
        let (f, p) = (cmd_n[i], prev_n[i]);
        assert!(
            f.abs() <= max_force_n,
            "sequence {seq}: |{f}| > {max_force_n}"
        );
        // One rounding of last + step, plus the rounding of this subtraction.
        let tol = f64::EPSILON * (f.abs().max(p.abs()) + step_n);
        assert!(
            (f - p).abs() <= step_n + tol,
            "sequence {seq}: step {p} -> {f} exceeds {step_n}"
        );
    }
}

#[test]
fn envelope_holds_for_a_million_random_sequences() {
    let mut rng = XorShift(SEED);
    let mut requests: u64 = 0;
    let mut completed_ramps: u64 = 0;
    let mut interrupted_ramps: u64 = 0;
    let mut hit_force_limit: u64 = 0;
    for seq in 0..SEQUENCES {
        let max_force_n = rng.log_uniform(1e-2, 1e6);
        // Force limit over step from 0.5 (one step crosses the whole range) to 300.
        let steps_per_full_range = rng.log_uniform(0.5, 300.0);
        let dt_s = [1e-3, 5e-4, 2e-3, rng.log_uniform(1e-4, 1e-2)][rng.below(4) as usize];
        let slew_n_per_s = max_force_n / steps_per_full_range / dt_s;
        let mut env = CommandEnvelope::new(max_force_n, slew_n_per_s, dt_s).unwrap();
        let step_n = env.max_step_n();
        let mut prev_n = [0.0; 2];
        let len = 1 + rng.below(24);
        for _ in 0..len {
            if rng.below(12) == 0 {
                // Safe state: ramp to zero, either to the end or interrupted.
                let budget = if rng.next() & 1 == 0 {
                    None
                } else {
                    Some(1 + rng.below(3))
                };
                let start = env.last_n();
                let bound = libm::ceil(start[0].abs().max(start[1].abs()) / step_n) as u64 + 1;
                let mut n = 0u64;
                loop {
                    if budget == Some(n) {
                        interrupted_ramps += 1;
                        break;
                    }
                    let (cmd, done) = env.ramp_to_zero();
                    n += 1;
                    check(&env, prev_n, cmd, seq);
                    for i in 0..2 {
                        // Toward zero, never across it.
                        assert!(cmd[i].abs() <= prev_n[i].abs(), "sequence {seq}: ramp grew");
                        assert!(
                            cmd[i] == 0.0 || cmd[i].signum() == prev_n[i].signum(),
                            "sequence {seq}: ramp crossed zero"
                        );
                    }
                    assert_eq!(done, cmd == [0.0, 0.0], "sequence {seq}");
                    prev_n = cmd;
                    if done {
                        assert!(n <= bound, "sequence {seq}: {n} ramp cycles > {bound}");
                        // Stays at zero.
                        let (again, still) = env.ramp_to_zero();
                        assert!(still && again == [0.0, 0.0], "sequence {seq}");
                        completed_ramps += 1;
                        break;
                    }
                    assert!(n <= bound, "sequence {seq}: ramp did not finish in {bound}");
                }
            } else {
                let req = [
                    request(&mut rng, max_force_n, prev_n[0]),
                    request(&mut rng, max_force_n, prev_n[1]),
                ];
                let (cmd, flags) = env.apply(req);
                requests += 1;
                check(&env, prev_n, cmd, seq);
                for i in 0..2 {
                    assert_eq!(flags.non_finite[i], !req[i].is_finite(), "sequence {seq}");
                    if cmd[i].abs() == max_force_n {
                        hit_force_limit += 1;
                    }
                }
                prev_n = cmd;
            }
        }
    }
    eprintln!(
        "{requests} requests, {completed_ramps} completed and {interrupted_ramps} \
         interrupted ramps, {hit_force_limit} commands at the force limit"
    );
    // The generator must actually exercise what the properties are about.
    assert!(requests >= 10_000_000, "{requests} requests");
    assert!(
        completed_ramps > 100_000,
        "{completed_ramps} completed ramps"
    );
    assert!(
        interrupted_ramps > 10_000,
        "{interrupted_ramps} interrupted ramps"
    );
    assert!(
        hit_force_limit > 100_000,
        "{hit_force_limit} commands at the limit"
    );
}
