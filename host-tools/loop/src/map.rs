//! The success map: closed-loop episodes grouped by cube place, and (feature `map`) the
//! PNG heat map over the table that `a3 eval --map` and `a3 verify --map` write.
//!
//! Each cell is one place of the evaluation: its colour is the share of its episodes that
//! lifted the cube (red 0 → green 1), its text the successes/tries and the closest
//! approach of the gripper to the cube over its episodes; trained places are ringed.
use crate::eval::EpisodeResult;
use serde::Serialize;

/// The episodes at one cube place.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Cell {
    /// Cube place (x, y), metres, table frame.
    pub xy: [f32; 2],
    /// Episodes run there.
    pub tries: usize,
    /// Of those, lifted.
    pub successes: usize,
    /// Smallest grip-site-to-cube distance over its episodes, metres.
    pub closest_m: f32,
    /// Whether the place lies inside the training region.
    pub in_training_region: bool,
}

/// Group `episodes` by place (bit-equal coordinates), ordered by x then y: the same
/// episodes give the same cells whatever order they ran in.
pub fn cells(episodes: &[EpisodeResult]) -> Vec<Cell> {
    let key = |p: [f32; 2]| (p[0].to_bits(), p[1].to_bits());
    let mut out: Vec<Cell> = Vec::new();
    for e in episodes {
        let lifted = usize::from(e.lifted_at.is_some());
        match out.iter_mut().find(|c| key(c.xy) == key(e.cube_xy)) {
            Some(c) => {
                c.tries += 1;
                c.successes += lifted;
                c.closest_m = c.closest_m.min(e.approach.closest_m);
            }
            None => out.push(Cell {
                xy: e.cube_xy,
                tries: 1,
                successes: lifted,
                closest_m: e.approach.closest_m,
                in_training_region: e.in_training_region,
            }),
        }
    }
    out.sort_by(|a, b| {
        a.xy[0]
            .total_cmp(&b.xy[0])
            .then(a.xy[1].total_cmp(&b.xy[1]))
    });
    out
}

/// The cell size along each axis (metres): the smallest spacing between distinct place
/// coordinates on that axis, or 2 cm where the places do not vary along it.
pub fn spacing(cells: &[Cell]) -> [f32; 2] {
    let along = |k: usize| {
        let mut v: Vec<f32> = cells.iter().map(|c| c.xy[k]).collect();
        v.sort_by(f32::total_cmp);
        v.dedup();
        v.windows(2)
            .map(|w| w[1] - w[0])
            .filter(|d| *d > 1e-6)
            .fold(f32::INFINITY, f32::min)
    };
    [along(0), along(1)].map(|d| if d.is_finite() { d } else { 0.02 })
}

/// The map's size in pixels (width, height).
pub const MAP_PX: (u32, u32) = (720, 560);

#[cfg(feature = "map")]
pub use draw::{render_png, write_png};

#[cfg(feature = "map")]
mod draw {
    use super::{spacing, Cell};
    use anyhow::{anyhow, Result};
    use plotters::prelude::*;
    use std::path::Path;

    const SIZE: (u32, u32) = super::MAP_PX;

    /// Red (0) → yellow (0.5) → green (1).
    fn colour(rate: f64) -> RGBColor {
        let r = rate.clamp(0.0, 1.0);
        let (red, green) = if r < 0.5 {
            (230.0, 60.0 + 340.0 * r)
        } else {
            (230.0 - 380.0 * (r - 0.5), 230.0)
        };
        RGBColor(red as u8, green as u8, 70)
    }

    /// The map as PNG bytes. Horizontal axis: table y (across the robot's front), vertical:
    /// table x. Drawn without text when no system font is usable (the cells still show).
    pub fn render_png(cells: &[Cell], trained: &[[f32; 2]], title: &str) -> Result<Vec<u8>> {
        let mut buf = vec![0u8; SIZE.0 as usize * SIZE.1 as usize * 3];
        if draw(&mut buf, cells, trained, title, true).is_err() {
            buf.iter_mut().for_each(|b| *b = 0);
            draw(&mut buf, cells, trained, title, false)?;
        }
        let img = image::RgbImage::from_raw(SIZE.0, SIZE.1, buf)
            .ok_or_else(|| anyhow!("success map: buffer size"))?;
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png)
            .map_err(|e| anyhow!("encoding the success map: {e}"))?;
        Ok(out.into_inner())
    }

    /// [`render_png`] written atomically to `path` (a failure leaves an earlier file as it was).
    pub fn write_png(path: &Path, cells: &[Cell], trained: &[[f32; 2]], title: &str) -> Result<()> {
        let png = render_png(cells, trained, title)?;
        a3rnn_data::fsutil::atomic_write_bytes(path, &png)
    }

    fn draw(
        buf: &mut [u8],
        cells: &[Cell],
        trained: &[[f32; 2]],
        title: &str,
        text: bool,
    ) -> Result<()> {
        let e = |x: &dyn std::fmt::Display| anyhow!("drawing the success map: {x}");
        let root = BitMapBackend::with_buffer(buf, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(&x))?;
        let [dx, dy] = spacing(cells).map(f64::from);
        let pts = cells.iter().map(|c| c.xy).chain(trained.iter().copied());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for p in pts {
            let (x, y) = (f64::from(p[0]), f64::from(p[1]));
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
        }
        if x0 > x1 {
            (x0, x1, y0, y1) = (0.0, 0.0, 0.0, 0.0);
        }
        let (xr, yr) = ((x0 - dx)..(x1 + dx), (y0 - dy)..(y1 + dy));
        let mut b = ChartBuilder::on(&root);
        b.margin(12);
        if text {
            b.caption(title, ("sans-serif", 20))
                .x_label_area_size(40)
                .y_label_area_size(60);
        }
        let mut chart = b.build_cartesian_2d(yr, xr).map_err(|x| e(&x))?;
        let mut mesh = chart.configure_mesh();
        mesh.disable_mesh();
        if text {
            mesh.x_desc("table y (m)")
                .y_desc("table x (m)")
                .label_style(("sans-serif", 13))
                .x_label_formatter(&|v| format!("{v:.2}"))
                .y_label_formatter(&|v| format!("{v:.2}"));
        } else {
            mesh.x_labels(0).y_labels(0);
        }
        mesh.draw().map_err(|x| e(&x))?;
        for c in cells {
            let (x, y) = (f64::from(c.xy[0]), f64::from(c.xy[1]));
            let rate = c.successes as f64 / c.tries.max(1) as f64;
            let lo = (y - 0.47 * dy, x - 0.47 * dx);
            let hi = (y + 0.47 * dy, x + 0.47 * dx);
            chart
                .draw_series([Rectangle::new([lo, hi], colour(rate).filled())])
                .map_err(|x| e(&x))?;
            if !c.in_training_region {
                // Outside the training region: a dashed-looking thin frame.
                chart
                    .draw_series([Rectangle::new([lo, hi], BLACK.mix(0.35).stroke_width(1))])
                    .map_err(|x| e(&x))?;
            }
            if text {
                let label = format!("{}/{}", c.successes, c.tries);
                let near = format!("{:.1} cm", 100.0 * c.closest_m);
                let style = ("sans-serif", 14).into_font().color(&BLACK);
                let small = ("sans-serif", 11).into_font().color(&BLACK);
                chart
                    .draw_series([
                        Text::new(label, (y - 0.3 * dy, x + 0.15 * dx), style),
                        Text::new(near, (y - 0.3 * dy, x - 0.2 * dx), small),
                    ])
                    .map_err(|x| e(&x))?;
            }
        }
        chart
            .draw_series(trained.iter().map(|p| {
                let c = (f64::from(p[1]), f64::from(p[0]));
                Circle::new(c, 9, BLACK.stroke_width(3))
            }))
            .map_err(|x| e(&x))?;
        root.present().map_err(|x| e(&x))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Approach;

    fn ep(xy: [f32; 2], lifted: bool, closest_m: f32) -> EpisodeResult {
        EpisodeResult {
            cube_xy: xy,
            held_out: true,
            in_training_region: xy[0] == 0.0,
            seed: 0,
            lifted_at: lifted.then_some(80),
            approach: Approach {
                closest_m,
                closed_at: Some(60),
                cube_rise_m: 0.0,
            },
            attention: Default::default(),
        }
    }

    #[test]
    fn cells_group_by_place_in_a_fixed_order_with_counts_and_closest_approach() {
        let eps = [
            ep([0.03, 0.1], false, 0.04),
            ep([0.0, -0.1], true, 0.002),
            ep([0.03, 0.1], true, 0.01),
            ep([0.0, 0.0], false, 0.03),
        ];
        let c = cells(&eps);
        let xy: Vec<[f32; 2]> = c.iter().map(|c| c.xy).collect();
        assert_eq!(xy, [[0.0, -0.1], [0.0, 0.0], [0.03, 0.1]]);
        assert_eq!((c[2].tries, c[2].successes, c[2].closest_m), (2, 1, 0.01));
        assert_eq!((c[0].tries, c[0].successes), (1, 1));
        assert!(c[0].in_training_region && !c[2].in_training_region);
        // Any order of the same episodes gives the same cells.
        let mut rev = eps.to_vec();
        rev.reverse();
        assert_eq!(cells(&rev), c);
        assert_eq!(spacing(&c), [0.03, 0.1]);
        assert_eq!(spacing(&c[..1]), [0.02, 0.02]);
    }

    #[cfg(feature = "map")]
    #[test]
    fn the_map_is_a_png_whose_cells_are_coloured_by_success() {
        let eps = [ep([0.0, -0.1], true, 0.002), ep([0.0, 0.1], false, 0.03)];
        let png = render_png(&cells(&eps), &[[0.0, -0.1]], "map").unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), MAP_PX);
        let has = |want: fn(&image::Rgb<u8>) -> bool| img.pixels().any(want);
        assert!(has(|p| p[1] > 200 && p[0] < 80), "a green (lifted) cell");
        assert!(has(|p| p[0] > 200 && p[1] < 80), "a red (missed) cell");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map.png");
        write_png(&path, &cells(&eps), &[], "map").unwrap();
        assert_eq!(&std::fs::read(&path).unwrap()[..8], b"\x89PNG\r\n\x1a\n");
    }
}
