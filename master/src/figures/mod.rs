//! The paper's figures ([`plot`], with [`tsne`] for the diversity embeddings) and tables
//! ([`report`]), made from run directories.

pub mod plot;
pub mod report;
pub mod tsne;
