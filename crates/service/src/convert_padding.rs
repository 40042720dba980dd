//! The robot padding of a request (`PlanOptions.robot_padding`, `ValidateRequest.robot_padding`).

use super::error::Violation;
use deft_core::robot::MAX_ROBOT_PADDING;

/// The violation of a padding outside [0, [`MAX_ROBOT_PADDING`]] m (or not finite), naming
/// `robot_padding`; none when it is in range or not set.
pub fn robot_padding(padding: Option<f64>) -> Option<Violation> {
    let p = padding?;
    (!(p.is_finite() && (0.0..=MAX_ROBOT_PADDING).contains(&p))).then(|| {
        Violation::new(
            "robot_padding",
            format!("is {p} m, must be a finite number in [0, {MAX_ROBOT_PADDING}] m"),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_the_field_and_the_range() {
        assert!(robot_padding(None).is_none());
        assert!(robot_padding(Some(0.0)).is_none());
        assert!(robot_padding(Some(MAX_ROBOT_PADDING)).is_none());
        for bad in [-0.01, 0.5, f64::INFINITY, f64::NAN] {
            let v = robot_padding(Some(bad)).unwrap();
            assert_eq!(v.field, "robot_padding");
            assert!(v.reason.contains("[0, 0.1]"), "{}", v.reason);
        }
    }
}
