//! cutpose-engine
