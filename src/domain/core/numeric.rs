//! Small numeric helpers shared by the matchers and checks of several
//! modules (the stereo matcher, the rectification alignment check), kept
//! apart so that sharing them imports nothing else.

/// Offset in [-0.5, 0.5] of the vertex of the parabola through (-1, a),
/// (0, b), (1, c) (the standard subpixel refinement of a discrete extremum);
/// 0 when the three values are collinear.
pub fn parabola_vertex(a: f64, b: f64, c: f64) -> f64 {
    let den = a - 2.0 * b + c;
    if den == 0.0 {
        0.0
    } else {
        (0.5 * (a - c) / den).clamp(-0.5, 0.5)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parabola_vertex_finds_vertex() {
        // y = (x - 0.25)^2 sampled at -1, 0, 1.
        let f = |x: f64| (x - 0.25) * (x - 0.25);
        assert!((parabola_vertex(f(-1.0), f(0.0), f(1.0)) - 0.25).abs() < 1e-12);
        assert_eq!(parabola_vertex(1.0, 1.0, 1.0), 0.0);
        assert_eq!(parabola_vertex(0.0, 1.0, 100.0), -0.5);
    }
}
