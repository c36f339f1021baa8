//! Tests against real graphs.
