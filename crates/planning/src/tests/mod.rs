//! The planning crate's tests that span its modules.

mod near_contact;
