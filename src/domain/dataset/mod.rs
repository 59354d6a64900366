//! The SCARED dataset that comes in (Allan et al., "Stereo correspondence
//! and reconstruction of endoscopic data challenge", 2021): a sequence's
//! per-frame files, their formats and where they live in
//! `dataset_N/keyframe_M/` ([`scared`]), which sequences a dataset root
//! holds and where a stage's outputs for one go ([`layout`]), and the ground
//! truth a synthetic dataset carries, bound to its sequences by content
//! ([`truth`]). The video, `rgb.mp4`, is the [`super::frames`] step's; what
//! scaredc publishes, the SCARED-C release, is [`super::reproject::release`]'s.

pub mod layout;
pub mod scared;
pub mod truth;
