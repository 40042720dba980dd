//! Trajectory timing: filled in by the timing work (issue 2, item 6).
