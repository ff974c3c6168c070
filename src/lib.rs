//! grtp: lifelong vehicle trajectory prediction with generative replay.
//!
//! The pipeline flows one way: [`data`] reads raw recordings into one model,
//! [`scenes`] cuts them into prediction scenes, [`store`] writes and reads task stores,
//! [`sim`] is a built-in traffic simulator that writes the raw formats.

pub mod atomic;
pub mod baseline;
pub mod data;
pub mod ingest;
pub mod metrics;
pub mod numeric;
pub mod predictor;
pub mod report;
pub mod scenes;
pub mod sim;
pub mod store;
