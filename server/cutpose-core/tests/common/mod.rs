//! Helpers shared by the integration tests.

pub mod accuracy;
pub mod scene;
