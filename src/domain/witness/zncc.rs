//! Zero-mean normalised cross-correlation (ZNCC) of a square template
//! against a block of candidate positions, and the analysis of the score
//! surface: peak, runner-up, sub-pixel vertex.
//!
//! ZNCC (e.g. R. Szeliski, *Computer Vision: Algorithms and Applications*,
//! 2nd ed., 2022, §9.1; J. P. Lewis, "Fast normalized cross-correlation",
//! Vision Interface 1995) is invariant to gain and offset between the two
//! images, which matters here: the two da Vinci cameras differ in exposure
//! and white balance, and the light moves with the scope. With a zero-mean
//! template `a`, ZNCC = sum(a b) / (|a| sqrt(sum b^2 - (sum b)^2 / n)), so the
//! candidate window's sums come from summed-area tables (F. Crow, SIGGRAPH
//! 1984) and only sum(a b) is computed per position. That sum is laid out
//! as one axpy per template pixel over a contiguous run of candidate x
//! positions, which the compiler vectorises; the brute-force search over
//! every disparity and vertical offset is then cheap enough (see the
//! witness's module doc for the timings).

use crate::domain::core::numeric::parabola_vertex;
use crate::domain::core::types::GreyImage;

/// A grey image with summed-area tables of its values and squared values
/// (f64: 1280 x 1024 x 255^2 overflows f32's exact range).
pub struct Plane {
    pub img: GreyImage,
    /// `(w + 1) x (h + 1)`, row-major; `sum[y][x]` = sum over [0, x) x [0, y).
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
}

impl Plane {
    pub fn new(img: GreyImage) -> Plane {
        let (w, h) = (img.width as usize, img.height as usize);
        let stride = w + 1;
        let mut sum = vec![0.0; stride * (h + 1)];
        let mut sum_sq = vec![0.0; stride * (h + 1)];
        for y in 0..h {
            let (mut row, mut row_sq) = (0.0, 0.0);
            for x in 0..w {
                let v = img.data[y * w + x] as f64;
                row += v;
                row_sq += v * v;
                sum[(y + 1) * stride + x + 1] = sum[y * stride + x + 1] + row;
                sum_sq[(y + 1) * stride + x + 1] = sum_sq[y * stride + x + 1] + row_sq;
            }
        }
        Plane { img, sum, sum_sq }
    }

    pub fn width(&self) -> i32 {
        self.img.width as i32
    }

    pub fn height(&self) -> i32 {
        self.img.height as i32
    }

    /// Whether the window of half-size `half` centred at (x, y) is inside.
    pub fn contains(&self, x: i32, y: i32, half: i32) -> bool {
        x - half >= 0 && y - half >= 0 && x + half < self.width() && y + half < self.height()
    }

    /// Sum and sum of squares over the window centred at (x, y) (inside).
    fn window_sums(&self, x: i32, y: i32, half: i32) -> (f64, f64) {
        let stride = self.img.width as usize + 1;
        let (x0, y0) = ((x - half) as usize, (y - half) as usize);
        let (x1, y1) = ((x + half + 1) as usize, (y + half + 1) as usize);
        let rect = |t: &[f64]| {
            t[y1 * stride + x1] - t[y0 * stride + x1] - t[y1 * stride + x0] + t[y0 * stride + x0]
        };
        (rect(&self.sum), rect(&self.sum_sq))
    }
}

/// A mean-subtracted square patch of a [`Plane`].
pub struct Template {
    values: Vec<f32>,
    norm: f64,
    half: i32,
}

impl Template {
    /// The patch centred at (x, y), or `None` when it leaves the image or is
    /// flat (no texture to correlate).
    pub fn new(plane: &Plane, x: i32, y: i32, half: i32) -> Option<Template> {
        if !plane.contains(x, y, half) {
            return None;
        }
        let side = (2 * half + 1) as usize;
        let mut values = Vec::with_capacity(side * side);
        for yy in y - half..=y + half {
            let row = plane.img.row(yy as u32);
            values.extend_from_slice(&row[(x - half) as usize..][..side]);
        }
        let mean = values.iter().map(|&v| v as f64).sum::<f64>() / values.len() as f64;
        values.iter_mut().for_each(|v| *v -= mean as f32);
        let norm = values
            .iter()
            .map(|&v| (v as f64).powi(2))
            .sum::<f64>()
            .sqrt();
        (norm > 1e-6).then_some(Template { values, norm, half })
    }

    pub fn half(&self) -> i32 {
        self.half
    }
}

/// ZNCC scores over a block of candidate centres: x in `x0 .. x0 + nx`,
/// y in `y0 .. y0 + ny`, row-major by y. Positions whose window leaves the
/// target image, or whose window is flat, score `NEG_INFINITY`.
pub struct Surface {
    pub x0: i32,
    pub y0: i32,
    pub nx: usize,
    pub ny: usize,
    pub scores: Vec<f32>,
}

/// A surface's best position, its runner-up and the sub-pixel vertex.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Peak {
    /// Integer candidate centre of the best score.
    pub x: i32,
    pub y: i32,
    pub score: f32,
    /// Best score at least `exclusion` cells away (Chebyshev) from the peak.
    pub runner_up: f32,
    /// Sub-pixel offsets of the vertex from (x, y), each in [-0.5, 0.5]
    /// ([`quadratic_vertex`]).
    pub sub_x: f64,
    pub sub_y: f64,
    /// Whether the peak lies on the block's edge, where it may be a
    /// truncated slope rather than a maximum.
    pub on_edge: bool,
}

impl Surface {
    /// Scores `tpl` against `target` at every candidate centre of the block.
    pub fn compute(
        tpl: &Template,
        target: &Plane,
        x0: i32,
        nx: usize,
        y0: i32,
        ny: usize,
    ) -> Surface {
        let h = tpl.half;
        let side = (2 * h + 1) as usize;
        let n = (side * side) as f64;
        let mut scores = vec![f32::NEG_INFINITY; nx * ny];
        // Candidate x positions whose window is inside the target.
        let xa = x0.max(h);
        let xb = (x0 + nx as i32).min(target.width() - h);
        if xb <= xa {
            return Surface {
                x0,
                y0,
                nx,
                ny,
                scores,
            };
        }
        let run = (xb - xa) as usize;
        let mut acc = vec![0f32; run];
        for (iy, cy) in (y0..y0 + ny as i32).enumerate() {
            if cy - h < 0 || cy + h >= target.height() {
                continue;
            }
            acc.iter_mut().for_each(|a| *a = 0.0);
            for ty in 0..side {
                let row = target.img.row((cy - h + ty as i32) as u32);
                let tpl_row = &tpl.values[ty * side..(ty + 1) * side];
                for (tx, &a) in tpl_row.iter().enumerate() {
                    // Candidate centre xa + k samples row[xa + k - h + tx].
                    let src = &row[(xa - h) as usize + tx..][..run];
                    for (s, &b) in acc.iter_mut().zip(src) {
                        *s += a * b;
                    }
                }
            }
            let out = &mut scores[iy * nx..(iy + 1) * nx];
            for (k, &sab) in acc.iter().enumerate() {
                let cx = xa + k as i32;
                let (sb, sbb) = target.window_sums(cx, cy, h);
                let var = sbb - sb * sb / n;
                if var > 1e-6 {
                    out[(cx - x0) as usize] = (sab as f64 / (tpl.norm * var.sqrt())) as f32;
                }
            }
        }
        Surface {
            x0,
            y0,
            nx,
            ny,
            scores,
        }
    }

    fn at(&self, ix: usize, iy: usize) -> f32 {
        self.scores[iy * self.nx + ix]
    }

    /// The best position (ties: smallest y, then smallest x, so the result
    /// never depends on scheduling), or `None` when nothing scored.
    pub fn peak(&self, exclusion: usize) -> Option<Peak> {
        let (mut best, mut bi) = (f32::NEG_INFINITY, None);
        for (i, &s) in self.scores.iter().enumerate() {
            if s > best {
                best = s;
                bi = Some(i);
            }
        }
        let bi = bi?;
        let (bx, by) = (bi % self.nx, bi / self.nx);
        let mut runner_up = f32::NEG_INFINITY;
        for iy in 0..self.ny {
            for ix in 0..self.nx {
                if ix.abs_diff(bx) >= exclusion || iy.abs_diff(by) >= exclusion {
                    runner_up = runner_up.max(self.at(ix, iy));
                }
            }
        }
        let on_edge = bx == 0 || by == 0 || bx + 1 == self.nx || by + 1 == self.ny;
        let (sub_x, sub_y) = if on_edge {
            (0.0, 0.0)
        } else {
            let n =
                std::array::from_fn(|j| std::array::from_fn(|i| self.at(bx + i - 1, by + j - 1)));
            quadratic_vertex(&n)
        };
        Some(Peak {
            x: self.x0 + bx as i32,
            y: self.y0 + by as i32,
            score: best,
            runner_up,
            sub_x,
            sub_y,
            on_edge,
        })
    }
}

/// Sub-pixel vertex of a peak from its 3x3 neighbourhood `n[dy + 1][dx + 1]`:
/// the least-squares quadratic s = a + b x + c y + d x^2 + e x y + f y^2 over
/// the nine samples (closed form on the 3x3 grid), whose maximum solves
/// [2d e; e 2f] (x, y) = -(b, c). Fitting x and y jointly matters for dy:
/// a ZNCC peak on oriented texture is an inclined ellipse, and separate 1-D
/// parabolas through it are pulled along the ellipse's axis. When the fit
/// is not a maximum (a ridge, a saddle, a missing neighbour), falls back to
/// the 1-D parabolas. Offsets are clamped to [-0.5, 0.5]: beyond that a
/// neighbour would have been the discrete peak.
pub fn quadratic_vertex(n: &[[f32; 3]; 3]) -> (f64, f64) {
    let s = |dx: i32, dy: i32| n[(dy + 1) as usize][(dx + 1) as usize] as f64;
    let one_d = || {
        let v = |a: f64, c: f64| {
            if a.is_finite() && c.is_finite() {
                parabola_vertex(a, s(0, 0), c)
            } else {
                0.0
            }
        };
        (v(s(-1, 0), s(1, 0)), v(s(0, -1), s(0, 1)))
    };
    if n.iter().flatten().any(|v| !v.is_finite()) {
        return one_d();
    }
    let (mut b, mut c, mut d, mut e, mut f) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for dy in -1..=1 {
        for dx in -1..=1 {
            let (x, y, v) = (dx as f64, dy as f64, s(dx, dy));
            b += x * v / 6.0;
            c += y * v / 6.0;
            d += (x * x - 2.0 / 3.0) * v / 2.0;
            f += (y * y - 2.0 / 3.0) * v / 2.0;
            e += x * y * v / 4.0;
        }
    }
    let det = 4.0 * d * f - e * e;
    if !(d < 0.0 && det > 0.0) {
        return one_d();
    }
    let x = (-2.0 * f * b + e * c) / det;
    let y = (-2.0 * d * c + e * b) / det;
    (x.clamp(-0.5, 0.5), y.clamp(-0.5, 0.5))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::Grid;

    fn texture(x: f64, y: f64) -> f32 {
        let v = (0.31 * x + 0.17 * y).sin()
            + (0.13 * x - 0.41 * y + 1.0).sin()
            + (0.57 * x + 0.23 * y + 2.0).sin()
            + (0.05 * x * y / 40.0).cos();
        (128.0 + 25.0 * v) as f32
    }

    fn plane(w: u32, h: u32, dx: f64, dy: f64, gain: f32, offset: f32) -> Plane {
        Plane::new(Grid::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| gain * texture((i % w) as f64 + dx, (i / w) as f64 + dy) + offset)
                .collect(),
        ))
    }

    /// Gain and offset do not change ZNCC; a self-match scores 1; a known
    /// sub-pixel shift is found at the right place with the right sign.
    #[test]
    fn zncc_finds_a_shift_under_gain_and_offset() {
        let left = plane(120, 90, 0.0, 0.0, 1.0, 0.0);
        // target(x, y) = left(x + 7.3, y - 1.4) * 0.7 + 20: the left's point
        // (40, 45) is at (32.7, 46.4) in the target.
        let target = plane(120, 90, 7.3, -1.4, 0.7, 20.0);
        let tpl = Template::new(&left, 40, 45, 6).unwrap();
        let own = Surface::compute(&tpl, &left, 35, 11, 40, 11)
            .peak(2)
            .unwrap();
        assert_eq!((own.x, own.y), (40, 45));
        assert!((own.score - 1.0).abs() < 1e-5, "{own:?}");
        let s = Surface::compute(&tpl, &target, 20, 30, 40, 13)
            .peak(2)
            .unwrap();
        let (x, y) = (s.x as f64 + s.sub_x, s.y as f64 + s.sub_y);
        assert!((x - 32.7).abs() < 0.15 && (y - 46.4).abs() < 0.15, "{s:?}");
        assert!(
            s.score > 0.95 && s.runner_up < s.score && !s.on_edge,
            "{s:?}"
        );
    }

    /// The joint quadratic recovers the vertex of an inclined elliptical
    /// peak, where 1-D parabolas through it are pulled off.
    #[test]
    fn quadratic_vertex_of_an_inclined_peak() {
        let (x0, y0) = (0.3, -0.2);
        let q = |x: f64, y: f64| {
            let (u, v) = (x - x0, y - y0);
            (1.0 - 0.5 * u * u - 0.8 * u * v - 0.6 * v * v) as f32
        };
        let n = std::array::from_fn(|j| std::array::from_fn(|i| q(i as f64 - 1.0, j as f64 - 1.0)));
        let (x, y) = quadratic_vertex(&n);
        assert!((x - x0).abs() < 1e-6 && (y - y0).abs() < 1e-6, "{x} {y}");
        let sep = parabola_vertex(n[1][0] as f64, n[1][1] as f64, n[1][2] as f64);
        assert!(
            (sep - x0).abs() > 0.1,
            "1-D parabola {sep} would be as good"
        );
        // A ridge along y falls back to the 1-D parabolas: x from the
        // middle row, no offset in y.
        let ridge = [[0.6, 1.0, 0.4]; 3];
        let (x, y) = quadratic_vertex(&ridge);
        assert!((x + 0.1).abs() < 1e-6 && y == 0.0, "{x} {y}");
    }

    /// Windows that leave the target score -inf, a flat template is refused,
    /// and a peak on the block's edge is reported as such.
    #[test]
    fn borders_and_flat_patches() {
        let left = plane(60, 40, 0.0, 0.0, 1.0, 0.0);
        let tpl = Template::new(&left, 30, 20, 5).unwrap();
        let s = Surface::compute(&tpl, &left, -3, 10, 0, 4);
        // x = -3..=4 and y = 0..=4 are all within 5 px of the border.
        assert!(s.scores.iter().all(|v| *v == f32::NEG_INFINITY));
        assert!(s.peak(2).is_none());
        assert!(Template::new(&left, 2, 20, 5).is_none());
        let flat = Plane::new(Grid::filled(30, 30, 77.0));
        assert!(Template::new(&flat, 15, 15, 5).is_none());
        let edge = Surface::compute(&tpl, &left, 30, 5, 18, 5).peak(2).unwrap();
        assert!(edge.on_edge && (edge.x, edge.y) == (30, 20), "{edge:?}");
    }
}
