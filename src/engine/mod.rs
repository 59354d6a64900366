//! The build engine: generic over what tasks do. Nothing here knows SCARED.
pub mod task;
