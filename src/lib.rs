//! grtp: lifelong vehicle trajectory prediction with generative replay.
//!
//! The pipeline flows one way: [`data`] reads raw recordings into one model,
//! [`scenes`] cuts them into prediction scenes, [`store`] writes and reads task stores,
//! [`sim`] is a built-in traffic simulator that writes the raw formats, [`predictor`]
//! trains and runs the task model, and [`divergence`] measures how far apart the traffic
//! of two tasks is (CKLD).

pub mod atomic;
pub mod baseline;
pub mod data;
pub mod divergence;
pub mod error;
pub mod experiments;
pub mod generative;
pub mod ingest;
pub mod metrics;
pub mod numeric;
pub mod predictor;
pub mod progress;
pub mod report;
pub mod scenes;
pub mod settings;
pub mod sim;
pub mod store;
pub mod strategies;
pub mod tensor_file;
