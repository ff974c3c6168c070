//! R2GAN, the generative memory (paper § "Generative Replay"): a Gaussian-process prior
//! ([`gp`]), the condition-driven scene generator ([`generator`]) and the kinematics
//! its windows keep ([`kinematics`]), the regression discriminator
//! ([`discriminator`]), their training and the LDM / LTM evolution steps
//! ([`training`], one iteration in [`iteration`], settings in [`options`], the replay mix in [`replay`]), generator
//! directories ([`store`]) with a condition bank ([`bank`]), sampling generated scenes
//! into a task store ([`sample`]), checkpoint selection by validation TSTR and CKLD
//! ([`selection`]) and quality checks ([`quality`]).

pub mod bank;
pub mod discriminator;
pub mod evaluation;
pub mod evolve;
pub mod generator;
pub mod gp;
pub mod iteration;
pub mod kinematics;
pub mod options;
pub mod quality;
pub mod replay;
pub mod sample;
pub mod scenes;
pub mod selection;
pub mod selection_options;
pub mod store;
pub mod training;
