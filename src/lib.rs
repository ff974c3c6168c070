//! grtp: lifelong vehicle trajectory prediction with generative replay.
//!
//! The pipeline flows one way: [`data`] reads raw recordings into one model,
//! [`scenes`] cuts them into prediction scenes, [`store`] writes and reads task stores,
//! [`samples`] gathers their scenes as normalised tensors, [`sim`] is a built-in
//! traffic simulator that writes the raw formats, [`predictor`] trains and runs the
//! task model, [`divergence`] measures how far apart the traffic of two tasks is
//! (CKLD), [`generative`] is the R2GAN memory, [`strategies`] the continual-learning
//! strategies and [`experiments`] the runs built from them. No module imports one that
//! imports it back.

pub mod atomic;
pub mod baseline;
pub mod cpu;
pub mod data;
pub mod divergence;
pub mod error;
pub mod experiments;
pub mod generative;
pub mod ingest;
pub mod metrics;
pub mod numeric;
pub mod optim;
pub mod predictor;
pub mod progress;
pub mod report;
pub mod samples;
pub mod scenes;
pub mod settings;
pub mod sim;
pub mod store;
pub mod strategies;
pub mod tensor_file;
