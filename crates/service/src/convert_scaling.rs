//! A request's scaling factors (`PlanOptions` / `ValidateRequest`
//! `max_velocity_scaling_factor`, `max_acceleration_scaling_factor`, `max_jerk_scaling_factor`) and
//! output sample period (`PlanOptions.sample_period`).

use super::error::Violation;
use deft_core::problem::Scaling;

/// Shortest accepted `sample_period`, s (2 kHz).
pub const MIN_SAMPLE_PERIOD: f64 = 5e-4;
/// Longest accepted `sample_period`, s.
pub const MAX_SAMPLE_PERIOD: f64 = 1.0;
/// Most points an answer may have (the same bound as a request's trajectory).
pub const MAX_ANSWER_POINTS: usize = 10_000;

/// The request's factors, the server's `default` for those not set; one violation per factor outside
/// (0, 1], named as the field.
pub fn scaling(
    velocity: Option<f64>,
    acceleration: Option<f64>,
    jerk: Option<f64>,
    default: Scaling,
    v: &mut Vec<Violation>,
) -> Scaling {
    let mut pick = |field: &str, x: Option<f64>, d: f64| match x {
        None => d,
        Some(x) if x.is_finite() && x > 0.0 && x <= 1.0 => x,
        Some(x) => {
            v.push(Violation::new(
                field,
                format!("is {x}, must be in (0, 1] (1.0 = the limits themselves)"),
            ));
            d
        }
    };
    Scaling {
        velocity: pick("max_velocity_scaling_factor", velocity, default.velocity),
        acceleration: pick(
            "max_acceleration_scaling_factor",
            acceleration,
            default.acceleration,
        ),
        jerk: pick("max_jerk_scaling_factor", jerk, default.jerk),
    }
}

/// The request's sample period, checked: in [`MIN_SAMPLE_PERIOD`, `MAX_SAMPLE_PERIOD`] s.
pub fn sample_period(p: Option<f64>, v: &mut Vec<Violation>) -> Option<f64> {
    match p {
        Some(x) if !(x.is_finite() && (MIN_SAMPLE_PERIOD..=MAX_SAMPLE_PERIOD).contains(&x)) => {
            v.push(Violation::new(
                "sample_period",
                format!("is {x} s, must be in [{MIN_SAMPLE_PERIOD}, {MAX_SAMPLE_PERIOD}] s"),
            ));
            None
        }
        p => p,
    }
}

/// Points of an answer of `duration` s resampled every `period` s
/// ([`deft_core::trajectory::interp::resample`]: the duration rounded up to a whole period).
pub fn answer_points(duration: f64, period: f64) -> usize {
    ((duration / period) - 1e-9).ceil().max(1.0) as usize + 1
}

/// Whether an answer of `duration` s resampled every `period` s fits [`MAX_ANSWER_POINTS`]; the
/// violation on `field` when it does not.
pub fn answer_fits(field: &str, period: f64, duration: f64) -> Result<(), Violation> {
    let points = answer_points(duration, period);
    if points > MAX_ANSWER_POINTS {
        return Err(Violation::new(
            field,
            format!(
                "the answer lasts {duration:.3} s: every {period} s that is {points} points, more \
                 than the {MAX_ANSWER_POINTS} an answer may have (use a longer period)"
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factors_outside_zero_one_are_refused_by_name() {
        let mut v = Vec::new();
        let s = scaling(Some(0.5), None, None, Scaling::FULL, &mut v);
        assert!(v.is_empty());
        assert_eq!((s.velocity, s.acceleration, s.jerk), (0.5, 1.0, 1.0));
        for bad in [0.0, -0.1, 1.01, f64::NAN, f64::INFINITY] {
            let mut v = Vec::new();
            scaling(None, Some(bad), Some(bad), Scaling::FULL, &mut v);
            let fields: Vec<_> = v.iter().map(|x| x.field.as_str()).collect();
            assert_eq!(
                fields,
                ["max_acceleration_scaling_factor", "max_jerk_scaling_factor"]
            );
        }
        let mut v = Vec::new();
        assert_eq!(sample_period(Some(0.001), &mut v), Some(0.001));
        assert_eq!(sample_period(Some(0.0001), &mut v), None);
        assert_eq!(v[0].field, "sample_period");
        assert_eq!(answer_points(1.2345, 0.001), 1236);
        assert!(answer_fits("sample_period", 0.001, 9.999).is_ok());
        let e = answer_fits("sample_period", 0.001, 10.0005).unwrap_err();
        assert!(e.reason.contains("10002 points"), "{}", e.reason);
    }
}
