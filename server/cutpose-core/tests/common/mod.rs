//! Helpers shared by the integration tests.

pub mod accuracy;
pub mod apple_scene;
pub mod scene;
