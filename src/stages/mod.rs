//! Pipeline stages: the bridge from `pipeline.toml` to engine tasks.
