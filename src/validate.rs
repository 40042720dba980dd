//! The validator: filled in by the validator work (issue 2, item 7).
