//! Runs as the datasets other tools load, and back: `fame dataset export` as a Hugging Face dataset or a
//! Minari dataset ([`hf`]) or a LeRobot v3 dataset ([`lerobot`]), and `fame dataset import minari`
//! ([`minari_import`]).

pub mod hf;
pub mod lerobot;
pub mod minari_import;
