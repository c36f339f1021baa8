//! Helpers shared by the integration tests.

pub mod row;
pub mod scene;
