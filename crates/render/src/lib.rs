//! Pictures of recorded episodes: an animated GIF (robots, pedestrians, POIs
//! visited / unvisited, each robot's current target, discomfort rings, a time
//! read-out) and an SVG of the whole trajectory. Returns bytes / strings; the
//! CLI writes the files.

pub mod bars;
pub mod plot;

use hsam_eval::Trajectory;
use hsam_sim::DVec2;
use tiny_skia::{FillRule, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

/// Rendering options.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    /// Image side (pixels).
    pub size: u32,
    /// Draw every `stride`-th recorded step.
    pub stride: usize,
    /// Delay between GIF frames (1/100 s).
    pub delay_cs: u16,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self { size: 640, stride: 2, delay_cs: 10 }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("image size {0} is outside 64..=2048 pixels")]
    Size(u32),
    #[error("stride must be at least 1")]
    Stride,
    #[error("the trajectory has no frames")]
    Empty,
    #[error("frame {0} does not exist: the trajectory has {1} frames")]
    Frame(usize, usize),
    #[error("GIF encoding failed: {0}")]
    Gif(#[from] gif::EncodingError),
}

// Palette (index order matters: 0 is the background).
const PALETTE: [[u8; 3]; 12] = [
    [255, 255, 255], // 0 background
    [225, 225, 225], // 1 grid / world border
    [40, 40, 40],    // 2 text
    [210, 60, 50],   // 3 pedestrian
    [245, 170, 160], // 4 discomfort ring
    [40, 110, 200],  // 5 robot
    [150, 190, 235], // 6 target line
    [240, 160, 30],  // 7 POI unvisited
    [60, 160, 80],   // 8 POI visited
    [120, 120, 120], // 9 obstacle
    [0, 0, 0],       // 10 collision marker
    [190, 210, 240], // 11 trail
];
const ROBOT_COLORS: [&str; 6] = ["#2870c8", "#8a3fc2", "#1b9e9e", "#c2407a", "#5a6e1e", "#b0701a"];

struct View {
    scale: f64,
    half: f64,
}

impl View {
    fn new(traj: &Trajectory, size: u32) -> Self {
        let half = traj.config.world.size / 2.0 + 2.0;
        Self { scale: f64::from(size) / (2.0 * half), half }
    }
    fn px(&self, p: DVec2) -> (f32, f32) {
        (((p.x + self.half) * self.scale) as f32, ((self.half - p.y) * self.scale) as f32)
    }
    fn len(&self, m: f64) -> f32 {
        (m * self.scale) as f32
    }
}

fn paint(i: usize) -> Paint<'static> {
    let [r, g, b] = PALETTE[i];
    let mut p = Paint::default();
    p.set_color_rgba8(r, g, b, 255);
    p.anti_alias = false;
    p
}

fn circle(pm: &mut Pixmap, c: (f32, f32), r: f32, color: usize) {
    if let Some(path) = PathBuilder::from_circle(c.0, c.1, r.max(1.0)) {
        pm.fill_path(&path, &paint(color), FillRule::Winding, Transform::identity(), None);
    }
}

fn ring(pm: &mut Pixmap, c: (f32, f32), r: f32, width: f32, color: usize) {
    if let Some(path) = PathBuilder::from_circle(c.0, c.1, r.max(1.0)) {
        let stroke = Stroke { width, ..Stroke::default() };
        pm.stroke_path(&path, &paint(color), &stroke, Transform::identity(), None);
    }
}

fn line(pm: &mut Pixmap, a: (f32, f32), b: (f32, f32), width: f32, color: usize) {
    let mut pb = PathBuilder::new();
    pb.move_to(a.0, a.1);
    pb.line_to(b.0, b.1);
    if let Some(path) = pb.finish() {
        let stroke = Stroke { width, ..Stroke::default() };
        pm.stroke_path(&path, &paint(color), &stroke, Transform::identity(), None);
    }
}

fn rect(pm: &mut Pixmap, x: f32, y: f32, w: f32, h: f32, color: usize) {
    if let Some(r) = Rect::from_xywh(x, y, w, h) {
        pm.fill_rect(r, &paint(color), Transform::identity(), None);
    }
}

/// 3×5 bitmap glyphs for the time read-out ("t=12.5s").
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '=' => [0, 7, 0, 7, 0],
        't' => [2, 7, 2, 2, 3],
        's' => [0, 3, 6, 1, 6],
        '/' => [1, 1, 2, 4, 4],
        _ => [0; 5],
    }
}

fn text(pm: &mut Pixmap, s: &str, x: f32, y: f32, px: f32) {
    for (k, c) in s.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3 {
                if bits & (4 >> col) != 0 {
                    rect(pm, x + (k as f32 * 4.0 + col as f32) * px, y + row as f32 * px, px, px, 2);
                }
            }
        }
    }
}

fn draw_frame(pm: &mut Pixmap, traj: &Trajectory, view: &View, f: usize) {
    let cfg = &traj.config;
    let frame = &traj.frames[f];
    pm.fill(tiny_skia::Color::WHITE);
    // World border and pedestrian circle.
    let h = cfg.world.size / 2.0;
    let corners = [DVec2::new(-h, -h), DVec2::new(h, -h), DVec2::new(h, h), DVec2::new(-h, h)];
    for k in 0..4 {
        line(pm, view.px(corners[k]), view.px(corners[(k + 1) % 4]), 1.0, 1);
    }
    ring(pm, view.px(DVec2::ZERO), view.len(cfg.humans.circle_radius), 1.0, 1);
    for poly in &cfg.world.obstacles {
        let mut pb = PathBuilder::new();
        for (k, v) in poly.iter().enumerate() {
            let (x, y) = view.px(DVec2::new(v[0], v[1]));
            if k == 0 { pb.move_to(x, y) } else { pb.line_to(x, y) }
        }
        pb.close();
        if let Some(path) = pb.finish() {
            pm.fill_path(&path, &paint(9), FillRule::Winding, Transform::identity(), None);
        }
    }
    // Trails.
    for k in 1..=f {
        for (a, b) in traj.frames[k - 1].robots.iter().zip(&traj.frames[k].robots) {
            line(pm, view.px(*a), view.px(*b), 1.0, 11);
        }
    }
    // Targets.
    for (r, t) in frame.robots.iter().zip(&frame.targets) {
        if let Some(t) = t {
            line(pm, view.px(*r), view.px(traj.pois[*t]), 1.0, 6);
        }
    }
    let poi_r = view.len(cfg.pois.visit_radius).max(3.0);
    for (p, &visited) in traj.pois.iter().zip(&frame.visited) {
        let c = view.px(*p);
        rect(pm, c.0 - poi_r, c.1 - poi_r, 2.0 * poi_r, 2.0 * poi_r, if visited { 8 } else { 7 });
    }
    for hp in &frame.humans {
        circle(pm, view.px(*hp), view.len(cfg.humans.radius).max(3.5), 3);
    }
    for (r, &disc) in frame.robots.iter().zip(&frame.discomfort) {
        let c = view.px(*r);
        if disc {
            ring(pm, c, view.len(cfg.robots.radius + cfg.reward.discomfort_dist).max(8.0), 2.0, 4);
        }
        circle(pm, c, view.len(cfg.robots.radius).max(4.5), 5);
    }
    let total = traj.frames.last().map_or(0.0, |l| l.time);
    text(pm, &format!("t={:.1}s/{:.1}s", frame.time, total), 6.0, 6.0, 2.0);
}

fn palette_index(rgb: [u8; 3], last: &mut usize) -> u8 {
    if PALETTE[*last] != rgb {
        *last = PALETTE
            .iter()
            .enumerate()
            .min_by_key(|(_, c)| c.iter().zip(&rgb).map(|(a, b)| (i32::from(*a) - i32::from(*b)).pow(2)).sum::<i32>())
            .map_or(0, |(i, _)| i);
    }
    *last as u8
}

/// Frame `f` of the episode as an RGB image (`size` × `size` × 3 bytes, rows
/// top to bottom): the same picture as that frame of [`gif`], trails included.
pub fn frame_rgb(traj: &Trajectory, f: usize, size: u32) -> Result<Vec<u8>, RenderError> {
    if !(64..=2048).contains(&size) {
        return Err(RenderError::Size(size));
    }
    if f >= traj.frames.len() {
        return Err(RenderError::Frame(f, traj.frames.len()));
    }
    let mut pm = Pixmap::new(size, size).ok_or(RenderError::Size(size))?;
    draw_frame(&mut pm, traj, &View::new(traj, size), f);
    // Every colour drawn is opaque, so the premultiplied RGBA bytes are plain RGB + 255.
    Ok(pm.data().chunks_exact(4).flat_map(|px| [px[0], px[1], px[2]]).collect())
}

/// Encodes the episode as an animated GIF.
pub fn gif(traj: &Trajectory, opts: &RenderOptions) -> Result<Vec<u8>, RenderError> {
    if !(64..=2048).contains(&opts.size) {
        return Err(RenderError::Size(opts.size));
    }
    if opts.stride == 0 {
        return Err(RenderError::Stride);
    }
    if traj.frames.is_empty() {
        return Err(RenderError::Empty);
    }
    let size = opts.size as u16;
    let view = View::new(traj, opts.size);
    let mut pm = Pixmap::new(opts.size, opts.size).ok_or(RenderError::Size(opts.size))?;
    let palette: Vec<u8> = PALETTE.iter().flatten().copied().collect();
    let mut out = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut out, size, size, &palette)?;
        enc.set_repeat(gif::Repeat::Infinite)?;
        let last = traj.frames.len() - 1;
        let mut picks: Vec<usize> = (0..=last).step_by(opts.stride).collect();
        if picks.last() != Some(&last) {
            picks.push(last);
        }
        let mut indices = vec![0u8; usize::from(size) * usize::from(size)];
        for f in picks {
            draw_frame(&mut pm, traj, &view, f);
            let mut cache = 0;
            for (px, idx) in pm.data().chunks_exact(4).zip(indices.iter_mut()) {
                *idx = palette_index([px[0], px[1], px[2]], &mut cache);
            }
            let mut frame = gif::Frame::from_indexed_pixels(size, size, indices.clone(), None);
            frame.delay = if f == last { 200 } else { opts.delay_cs };
            enc.write_frame(&frame)?;
        }
    }
    Ok(out)
}

/// The whole trajectory as an SVG: paths of robots (one colour each) and
/// pedestrians, POIs coloured by the robot that visited them, final positions.
pub fn svg(traj: &Trajectory) -> String {
    use std::fmt::Write as _;
    let cfg = &traj.config;
    let half = cfg.world.size / 2.0 + 2.0;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" viewBox="{} {} {} {}" width="640" height="640">"#,
        -half,
        -half,
        2.0 * half,
        2.0 * half
    );
    let _ = writeln!(s, r#"<rect x="{}" y="{}" width="{}" height="{}" fill="white"/>"#, -half, -half, 2.0 * half, 2.0 * half);
    let _ = writeln!(s, r#"<g transform="scale(1,-1)">"#);
    let h = cfg.world.size / 2.0;
    let _ = writeln!(
        s,
        r##"<rect x="{}" y="{}" width="{}" height="{}" fill="none" stroke="#ccc" stroke-width="0.1"/>"##,
        -h,
        -h,
        2.0 * h,
        2.0 * h
    );
    let _ = writeln!(s, r##"<circle r="{}" fill="none" stroke="#ccc" stroke-width="0.1"/>"##, cfg.humans.circle_radius);
    for poly in &cfg.world.obstacles {
        let pts: Vec<String> = poly.iter().map(|v| format!("{},{}", v[0], v[1])).collect();
        let _ = writeln!(s, r##"<polygon points="{}" fill="#888"/>"##, pts.join(" "));
    }
    let path_of = |pts: &mut dyn Iterator<Item = DVec2>| pts.map(|p| format!("{:.3},{:.3}", p.x, p.y)).collect::<Vec<_>>().join(" ");
    let n_h = traj.frames.first().map_or(0, |f| f.humans.len());
    for j in 0..n_h {
        let pts = path_of(&mut traj.frames.iter().map(|f| f.humans[j]));
        let _ = writeln!(s, r##"<polyline points="{pts}" fill="none" stroke="#e8a09a" stroke-width="0.06"/>"##);
    }
    let n_r = traj.frames.first().map_or(0, |f| f.robots.len());
    for i in 0..n_r {
        let color = ROBOT_COLORS[i % ROBOT_COLORS.len()];
        let pts = path_of(&mut traj.frames.iter().map(|f| f.robots[i]));
        let _ = writeln!(s, r#"<polyline points="{pts}" fill="none" stroke="{color}" stroke-width="0.12"/>"#);
    }
    // Who visited each POI: the robot whose target it was when it turned visited.
    let mut visitor = vec![None; traj.pois.len()];
    for w in traj.frames.windows(2) {
        for (k, v) in visitor.iter_mut().enumerate() {
            if !w[0].visited[k] && w[1].visited[k] {
                *v = w[0].targets.iter().position(|t| *t == Some(k)).or_else(|| w[1].targets.iter().position(|t| *t == Some(k)));
            }
        }
    }
    for (p, v) in traj.pois.iter().zip(&visitor) {
        let fill = v.map_or("#f0a01e", |i| ROBOT_COLORS[i % ROBOT_COLORS.len()]);
        let _ = writeln!(
            s,
            r##"<rect x="{}" y="{}" width="0.8" height="0.8" fill="{fill}" stroke="#333" stroke-width="0.05"/>"##,
            p.x - 0.4,
            p.y - 0.4
        );
    }
    if let Some(last) = traj.frames.last() {
        for hp in &last.humans {
            let _ = writeln!(s, r##"<circle cx="{}" cy="{}" r="{}" fill="#d23c32"/>"##, hp.x, hp.y, cfg.humans.radius);
        }
        // Where the episode left each robot going: a dashed line to its target while that POI is unvisited.
        for (i, (rp, t)) in last.robots.iter().zip(&last.targets).enumerate() {
            let Some(&k) = t.as_ref().filter(|&&k| !last.visited[k]) else { continue };
            let color = ROBOT_COLORS[i % ROBOT_COLORS.len()];
            let tp = traj.pois[k];
            let _ = writeln!(
                s,
                r#"<line x1="{}" y1="{}" x2="{}" y2="{}" stroke="{color}" stroke-width="0.08" stroke-dasharray="0.4 0.3" class="target"/>"#,
                rp.x, rp.y, tp.x, tp.y
            );
        }
        for (i, rp) in last.robots.iter().enumerate() {
            let color = ROBOT_COLORS[i % ROBOT_COLORS.len()];
            let _ = writeln!(s, r#"<circle cx="{}" cy="{}" r="{}" fill="{color}"/>"#, rp.x, rp.y, cfg.robots.radius);
        }
    }
    let _ = writeln!(s, "</g>");
    let end = traj.frames.last().map_or(0.0, |l| l.time);
    let visited = traj.frames.last().map_or(0, |l| l.visited.iter().filter(|v| **v).count());
    let _ = writeln!(
        s,
        r#"<text x="{}" y="{}" font-size="1.6" font-family="sans-serif">{} seed {} — t = {:.1} s, {}/{} POIs visited</text>"#,
        -half + 0.5,
        -half + 2.0,
        cfg.name,
        traj.seed,
        end,
        visited,
        traj.pois.len()
    );
    let _ = writeln!(s, "</svg>");
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use hsam_sim::{Action, Controller, ControllerError, Env, SimConfig};

    /// Gives every deciding robot the first unvisited POI no other robot holds, and never moves.
    struct Parked;

    impl Controller for Parked {
        fn reset(&mut self, _: &Env, _: u64) -> Result<(), ControllerError> {
            Ok(())
        }
        fn act(&mut self, env: &Env, a: &mut Action) -> Result<(), ControllerError> {
            for i in env.needs_decision().collect::<Vec<_>>() {
                let held: Vec<Option<usize>> = env.robots().iter().map(|r| r.target).chain(a.targets.iter().copied()).collect();
                a.targets[i] = env.unvisited().find(|k| !held.contains(&Some(*k)));
            }
            a.velocities.iter_mut().for_each(|v| *v = DVec2::ZERO);
            Ok(())
        }
    }

    fn target_lines(svg: &str) -> Vec<[f64; 4]> {
        svg.lines()
            .filter(|l| l.contains(r#"class="target""#))
            .map(|l| {
                let attr = |name: &str| -> f64 {
                    let start = l.find(&format!(r#"{name}=""#)).map(|i| i + name.len() + 2).unwrap_or(0);
                    l[start..].split('"').next().and_then(|v| v.parse().ok()).unwrap_or(f64::NAN)
                };
                [attr("x1"), attr("y1"), attr("x2"), attr("y2")]
            })
            .collect()
    }

    #[test]
    fn svg_draws_each_robot_to_its_unvisited_target() {
        let cfg: SimConfig = toml::from_str(
            r#"
            name = "parked"
            time_limit = 3.0
            robots = { count = 3 }
            humans = { count = 2 }
            pois = { count = 5 }
            "#,
        )
        .unwrap();
        let (_, mut traj) = hsam_eval::record_episode(&cfg, &mut Parked, 7).unwrap();
        let last = traj.frames.last().unwrap().clone();
        assert!(last.targets.iter().all(Option::is_some) && last.visited.iter().all(|v| !v), "{:?}", last.targets);
        let lines = target_lines(&svg(&traj));
        assert_eq!(lines.len(), 3);
        for ((line, r), t) in lines.iter().zip(&last.robots).zip(&last.targets) {
            let p = traj.pois[t.unwrap()];
            assert_eq!(*line, [r.x, r.y, p.x, p.y]);
        }
        // A target visited by the last frame gets no line.
        let k = last.targets[1].unwrap();
        traj.frames.last_mut().unwrap().visited[k] = true;
        let lines = target_lines(&svg(&traj));
        assert_eq!(lines.len(), 2);
        assert!(lines.iter().all(|l| [l[2], l[3]] != [traj.pois[k].x, traj.pois[k].y]));
    }
}
