//! Helpers shared by the integration tests.

pub mod apple_scene;
pub mod scene;
