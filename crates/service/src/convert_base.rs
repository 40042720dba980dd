//! What every proto → domain conversion uses: the list of [`Violation`]s a conversion refuses with
//! ([`Violations`]), [`nest`] to prefix their fields with the parent's path, the service's own
//! `TryFrom` ([`FromProto`]), a request's required and optional sub-messages, and the small field
//! checks (finite numbers, joint vectors).

use super::error::Violation;
use deft_core::robot::{DOF, Joints};

/// Conversion errors: every bad field found (at least one).
pub type Violations = Vec<Violation>;

/// Prefix the fields of `violations` with `parent` (`nest("problem", ..)`: `start[2]` becomes
/// `problem.start[2]`).
pub fn nest(parent: &str) -> impl Fn(Violations) -> Violations + '_ {
    move |vs| {
        vs.into_iter()
            .map(|v| Violation {
                field: if v.field.is_empty() {
                    parent.to_string()
                } else if v.field.starts_with('[') {
                    format!("{parent}{}", v.field)
                } else {
                    format!("{parent}.{}", v.field)
                },
                reason: v.reason,
            })
            .collect()
    }
}

/// One violation of `field`.
pub(crate) fn one(field: impl Into<String>, reason: impl Into<String>) -> Violations {
    vec![Violation::new(field, reason)]
}

/// `x`, with a violation of `field` in `out` when it is not finite.
pub(crate) fn finite(field: &str, x: f64, out: &mut Violations) -> f64 {
    if !x.is_finite() {
        out.push(Violation::new(
            field,
            format!("is {x}, not a finite number"),
        ));
    }
    x
}

/// A joint vector: exactly 7 finite values.
pub fn joints(field: &str, v: &[f64]) -> Result<Joints, Violations> {
    let q: Joints = v.try_into().map_err(|_| {
        one(
            field,
            format!("has {} values, expected {DOF} (one per joint)", v.len()),
        )
    })?;
    let bad: Violations = q
        .iter()
        .enumerate()
        .filter(|(_, x)| !x.is_finite())
        .map(|(j, x)| {
            Violation::new(
                format!("{field}[{j}]"),
                format!("is {x}, not a finite number"),
            )
        })
        .collect();
    if bad.is_empty() { Ok(q) } else { Err(bad) }
}

/// A domain value read from a proto message and what reading it needs (the nominal limits, the joint
/// names, the request's context), refused by field. The service's own `TryFrom`: the domain types live
/// in the crates below, which know nothing of the proto, and the orphan rule forbids implementing std's
/// `TryFrom<(message, context)>` for them here.
pub trait FromProto<T>: Sized {
    fn from_proto(value: T) -> Result<Self, Violations>;
}
/// A request's required sub-message `field`, converted; "is required" when absent, its violations
/// nested under `field` otherwise.
pub fn required<M, T>(
    field: &str,
    message: Option<M>,
    convert: impl FnOnce(M) -> Result<T, Violations>,
    v: &mut Violations,
) -> Option<T> {
    match message {
        None => {
            v.push(Violation::new(field, "is required"));
            None
        }
        Some(m) => convert(m).map_err(|e| v.extend(nest(field)(e))).ok(),
    }
}

/// A request's optional sub-message `field`: `Some(None)` when absent, `None` when it is bad (its
/// violations nested under `field`).
pub fn optional<M, T>(
    field: &str,
    message: Option<M>,
    convert: impl FnOnce(M) -> Result<T, Violations>,
    v: &mut Violations,
) -> Option<Option<T>> {
    match message {
        None => Some(None),
        Some(m) => convert(m)
            .map(Some)
            .map_err(|e| v.extend(nest(field)(e)))
            .ok(),
    }
}
