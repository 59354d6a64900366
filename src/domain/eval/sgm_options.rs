//! The `eval` stage's overrides of the built-in matcher's params
//! ([`SgmOptions`]) and their `auto` resolution from the image width, beside
//! the matcher's own [`SgmParams`] (Hirschmüller 2008, `domain::matcher::sgm`).

use anyhow::ensure;
use serde::{Deserialize, Serialize};

use crate::domain::matcher::sgm::SgmParams;

/// Overrides of the built-in matcher's params; an unset one follows the
/// image width (see [`SgmOptions::resolve`]) or [`SgmParams::default`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SgmOptions {
    pub max_disp: Option<u32>,
    pub scale: Option<f64>,
    pub p1: Option<u16>,
    pub p2: Option<u16>,
    pub lr_max_diff: Option<u32>,
}

/// Widest image the matcher works on by default (SCARED's 1280 px frames
/// are matched at half size, as [`SgmParams::default`]).
const AUTO_MATCH_WIDTH: f64 = 640.0;

impl SgmOptions {
    /// The matcher's params for images `width` px wide. Unset `max_disp` is
    /// a fifth of the width rounded up to 16 (SCARED's 1280 px frames reach
    /// ~200 px of disparity at 20-30 mm: 256, as the default); unset `scale`
    /// matches at most [`AUTO_MATCH_WIDTH`] px wide.
    pub fn resolve(&self, width: u32) -> SgmParams {
        let d = SgmParams::default();
        let auto_max_disp = ((width / 5).div_ceil(16).max(1) * 16).min(width.max(1));
        SgmParams {
            max_disp: self.max_disp.unwrap_or(auto_max_disp),
            p1: self.p1.unwrap_or(d.p1),
            p2: self.p2.unwrap_or(d.p2),
            scale: self
                .scale
                .unwrap_or((AUTO_MATCH_WIDTH / width.max(1) as f64).min(1.0)),
            lr_max_diff: self.lr_max_diff.unwrap_or(d.lr_max_diff),
        }
    }

    /// These options with the unset `max_disp` and `scale` resolved for
    /// images `width` px wide (see [`SgmOptions::resolve`]), and the values
    /// so resolved by name (`sgm.max_disp`), for the key and `explain`.
    pub fn with_auto_resolved(&self, width: u32) -> (SgmOptions, Vec<(String, serde_json::Value)>) {
        let r = self.resolve(width);
        let mut auto = Vec::new();
        if self.max_disp.is_none() {
            auto.push(("sgm.max_disp".to_string(), r.max_disp.into()));
        }
        if self.scale.is_none() {
            auto.push(("sgm.scale".to_string(), r.scale.into()));
        }
        let options = SgmOptions {
            max_disp: Some(r.max_disp),
            scale: Some(r.scale),
            ..*self
        };
        (options, auto)
    }

    /// Refuses a scale outside (0, 1] and a zero `max_disp`.
    pub fn validate(&self) -> anyhow::Result<()> {
        if let Some(s) = self.scale {
            ensure!(s > 0.0 && s <= 1.0, "sgm.scale must be in (0, 1], got {s}");
        }
        ensure!(self.max_disp != Some(0), "sgm.max_disp must be at least 1");
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sgm_options_follow_the_image_width() {
        // SCARED full size: the matcher's own defaults.
        assert_eq!(SgmOptions::default().resolve(1280), SgmParams::default());
        // The synthetic default size: full resolution, 64 disparities.
        let small = SgmOptions::default().resolve(320);
        assert_eq!((small.max_disp, small.scale), (64, 1.0));
        let given = SgmOptions {
            max_disp: Some(40),
            scale: Some(0.75),
            ..Default::default()
        }
        .resolve(320);
        assert_eq!((given.max_disp, given.scale, given.p2), (40, 0.75, 120));
        assert_eq!(SgmOptions::default().resolve(30).max_disp, 16);
    }

    #[test]
    fn auto_resolution_names_only_the_unset_values() {
        let (o, auto) = SgmOptions::default().with_auto_resolved(320);
        assert_eq!((o.max_disp, o.scale), (Some(64), Some(1.0)));
        let names: Vec<&str> = auto.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["sgm.max_disp", "sgm.scale"]);
        assert_eq!(auto[0].1, serde_json::json!(64));
        let given = SgmOptions {
            max_disp: Some(40),
            ..Default::default()
        };
        let (o, auto) = given.with_auto_resolved(320);
        assert_eq!(o.max_disp, Some(40));
        assert_eq!(auto.len(), 1);
    }
}
