//! Helpers shared by the integration tests.

pub mod accuracy;
pub mod apple_scene;
pub mod row;
pub mod scene;
