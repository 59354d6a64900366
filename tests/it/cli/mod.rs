//! The command line itself, through the real binary, without a pipeline
//! run on SCARED data: pipes and `--json` output ([`behaviour`]), the
//! stereo utility commands ([`stereo`]), `check-calibration` on one pair
//! ([`check_calibration`]), and `synth`'s flags ([`synth_cases`]). What a
//! command does to a build is `engine`'s; what the SCARED stages produce is
//! `pipeline`'s.

mod behaviour;
mod check_calibration;
mod stereo;
mod synth_cases;
