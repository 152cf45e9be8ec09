//! The 3D view: the frame's mesh with the label overlay (or another
//! mode's texture, or the player's view of its layers), orbit and dolly,
//! and painting on the surface.

use egui::{Color32, PointerButton, Pos2, Sense};
use glam::Vec2;

use crate::studio::panels::canvas::Surface;
use fvv_core::raster::pick;

use crate::studio::view3d::{self, MeshCallback};
use crate::studio::{Command, StudioApp, Tool, ViewMode};

impl StudioApp {
    pub(in crate::studio) fn view_3d(&mut self, ui: &mut egui::Ui, rect: egui::Rect) {
        // The mode selector above the view.
        let strip = egui::Rect::from_min_max(rect.min, Pos2::new(rect.max.x, rect.min.y + 24.0));
        ui.scope_builder(egui::UiBuilder::new().max_rect(strip), |ui| {
            ui.horizontal(|ui| self.view_modes(ui));
        });
        let rect = egui::Rect::from_min_max(Pos2::new(rect.min.x, strip.max.y), rect.max);
        let resp = ui.interact(rect, egui::Id::unique("view-3d"), Sense::click_and_drag());
        let painter = ui.painter_at(rect);
        if !self.wgpu {
            painter.rect_filled(rect, 0.0, Color32::from_gray(24));
            painter.text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                "3D view needs the wgpu renderer",
                egui::FontId::proportional(14.0),
                Color32::GRAY,
            );
            return;
        }
        let mode = self.view_mode();
        // The played view shows no labels: there a drag orbits.
        let paint_here =
            self.paint_in_3d && !matches!(self.tool, Tool::Polygon) && mode != ViewMode::Played;
        let split_x = self
            .open
            .as_ref()
            .map_or(0.5, |o| o.relight.split)
            .mul_add(rect.width(), rect.left());
        let splitting = mode == ViewMode::Wipe && self.wipe_drag(&resp, rect, split_x);
        if splitting {
            // The wipe's line follows the pointer, nothing else does.
        } else if resp.dragged_by(PointerButton::Secondary)
            || resp.dragged_by(PointerButton::Middle)
            || (!paint_here && resp.dragged_by(PointerButton::Primary))
        {
            let d = resp.drag_delta();
            self.orbit.yaw -= d.x * 0.01;
            self.orbit.pitch = (self.orbit.pitch + d.y * 0.01).clamp(-1.4, 1.4);
        }
        let scroll = ui.input(|i| i.smooth_scroll_delta.y);
        if resp.hovered() && scroll != 0.0 {
            self.orbit.distance = (self.orbit.distance * (-scroll * 0.002).exp()).clamp(0.3, 20.0);
        }
        let ppp = ui.ctx().pixels_per_point();
        let size = [
            (rect.width() * ppp).round().max(1.0) as u32,
            (rect.height() * ppp).round().max(1.0) as u32,
        ];
        let Some(cam) = self.orbit.camera(size[0], size[1]) else {
            return;
        };
        if let Some(o) = &mut self.open {
            o.relight.view_size = size;
        }
        if paint_here
            && !splitting
            && let Some(o) = &self.open
        {
            let (pressed, down, released, pos) = ui.input(|i| {
                (
                    i.pointer.primary_pressed(),
                    i.pointer.primary_down(),
                    i.pointer.primary_released(),
                    i.pointer.interact_pos(),
                )
            });
            let hit = pos.filter(|p| rect.contains(*p)).and_then(|p| {
                let (x, y) = ((p.x - rect.left()) * ppp, (p.y - rect.top()) * ppp);
                let (_, positions) = o.positions.as_ref()?;
                let topo = &o.seq.scene().topology;
                let (t, b, _) = pick(&cam, positions, &topo.tris, x, y)?;
                let tu = topo.tri_uvs.get(t as usize)?;
                let uv = topo.uvs[tu[0] as usize] * b[0]
                    + topo.uvs[tu[1] as usize] * b[1]
                    + topo.uvs[tu[2] as usize] * b[2];
                let s = o.doc.data.uv_size as f32;
                let chart = *o.charts.get(t as usize)?;
                Some((Vec2::new(uv.x * s, (1.0 - uv.y) * s), chart))
            });
            self.surface_input(resp.hovered(), pressed, down, released, hit);
        }
        let mut uniforms = view3d::uniforms_for(&cam, self.orbit.target);
        if !matches!(mode, ViewMode::Captured | ViewMode::Materials) {
            // These textures are shaded already (or are data): no head light.
            uniforms.eye_dir[3] = 0.0;
        }
        let played = if mode == ViewMode::Played {
            self.played_view(cam)
        } else {
            None
        };
        let cb = MeshCallback {
            uniforms,
            size,
            pending: self.pending3d.clone(),
            played,
        };
        painter.add(egui_wgpu::Callback::new_paint_callback(rect, cb));
        if mode == ViewMode::Wipe {
            painter.line_segment(
                [
                    Pos2::new(split_x, rect.top()),
                    Pos2::new(split_x, rect.bottom()),
                ],
                egui::Stroke::new(2.0, Color32::from_rgb(255, 210, 90)),
            );
        }
    }

    /// Dragging the wipe's split line, which a press near it starts.
    /// True while it is being dragged.
    fn wipe_drag(&mut self, resp: &egui::Response, rect: egui::Rect, split_x: f32) -> bool {
        let Some(o) = &mut self.open else {
            return false;
        };
        let r = &mut o.relight;
        if resp.drag_started_by(PointerButton::Primary) {
            r.dragging_split = resp
                .interact_pointer_pos()
                .is_some_and(|p| (p.x - split_x).abs() < 10.0);
        }
        if !r.dragging_split {
            return false;
        }
        if let Some(p) = resp.interact_pointer_pos() {
            r.split = ((p.x - rect.left()) / rect.width().max(1.0)).clamp(0.0, 1.0);
        }
        if resp.drag_stopped() || !resp.dragged() {
            r.dragging_split = false;
        }
        true
    }

    /// Pointer input on the surface for the active tool. `hit` is the
    /// texel under the pointer and the UV chart it lies in. Consecutive
    /// hits in one chart join with a line, as on the canvas; when the
    /// pointer crosses into another chart (a UV seam: the next texel is far
    /// away in the atlas) or leaves the surface, the pen is lifted, so the
    /// stroke paints nothing that the pointer did not pass over.
    pub(in crate::studio) fn surface_input(
        &mut self,
        over: bool,
        pressed: bool,
        down: bool,
        released: bool,
        hit: Option<(Vec2, u32)>,
    ) {
        let chart = hit.map(|h| h.1);
        if self.stroke_on == Some(Surface::View3d) && down && chart != self.stroke_chart {
            self.push(Command::StrokeLift);
        }
        self.stroke_chart = chart;
        self.tool_input(
            Surface::View3d,
            over,
            pressed,
            down,
            released,
            false,
            hit.map(|h| h.0),
        );
    }
}

#[cfg(test)]
mod tests {
    use fvv_core::project::{self, MaterialEntry, ProjectData, Settings, Slot, ViewState};
    use fvv_core::raster::{NO_TRI, rasterize_uv};
    use glam::Vec2;

    use crate::studio::{Command, StudioApp};

    const UV: u32 = 128;

    /// A drag on the surface from texel `a` in one chart to texel `b` in
    /// another (`charts` as the hits report them); returns the labels.
    fn drag(dir: &std::path::Path, a: Vec2, b: Vec2, charts: (u32, u32)) -> Vec<u8> {
        let mut app = StudioApp::headless(Some(dir));
        app.push(Command::Settings(Settings {
            brush_radius: 2.0,
            ..Settings::default()
        }));
        app.process();
        app.surface_input(true, true, true, false, Some((a, charts.0)));
        app.process();
        // Halfway there the pointer is on the other chart already.
        app.surface_input(true, false, true, false, Some((b, charts.1)));
        app.process();
        app.surface_input(true, false, false, true, Some((b, charts.1)));
        app.process();
        app.document()
            .and_then(|d| d.current_labels())
            .map(|m| m.ids.clone())
            .unwrap_or_default()
    }

    #[test]
    fn a_drag_across_a_seam_paints_only_where_the_pointer_was() {
        let tmp = tempfile::tempdir().expect("tempdir");
        let scene = tmp.path().join("scene");
        let params = fvv_samples::SampleParams {
            frames: 1,
            image_size: 64,
            uv_size: 64,
            ..Default::default()
        };
        fvv_samples::write_sample(&scene, &params, &|_, _| {}).expect("sample");
        let proj = tmp.path().join("p.fvvproj");
        let data = ProjectData {
            relight: Default::default(),
            scene: project::relative_scene_path(&proj, &scene),
            uv_size: UV,
            materials: vec![MaterialEntry {
                id: 1,
                name: "m".into(),
                colour: [255, 0, 0],
                visible: true,
                locked: false,
            }],
            labels: Default::default(),
            confidence: Default::default(),
            settings: Settings::default(),
            view: ViewState::default(),
        };
        project::save(&proj, &data, Slot::Main).expect("project");
        // Two texels in different charts, far apart in the atlas.
        let topo = fvv_core::scene::Scene::open(&scene)
            .expect("scene")
            .topology;
        let charts = fvv_core::mesh::uv_charts(&topo.tri_uvs);
        let vis = rasterize_uv(&topo.uvs, &topo.tri_uvs, UV, UV);
        let chart_at = |x: u32, y: u32| {
            let t = vis.tri[(y * UV + x) as usize];
            (t != NO_TRI).then(|| charts[t as usize])
        };
        let texels: Vec<(u32, u32, u32)> = (0..UV * UV)
            .filter_map(|i| Some((i % UV, i / UV, chart_at(i % UV, i / UV)?)))
            .collect();
        let &(ax, ay, ca) = texels.first().expect("a chart texel");
        let &(bx, by, cb) = texels
            .iter()
            .rev()
            .find(|t| t.2 != ca && (t.0.abs_diff(ax) + t.1.abs_diff(ay)) > 40)
            .expect("a far texel in another chart");
        let (a, b) = (
            Vec2::new(ax as f32 + 0.5, ay as f32 + 0.5),
            Vec2::new(bx as f32 + 0.5, by as f32 + 0.5),
        );
        let mid = (a + b) * 0.5;
        let at = |ids: &[u8], p: Vec2| ids[(p.y as u32 * UV + p.x as u32) as usize];
        let across = drag(&proj, a, b, (ca, cb));
        assert_eq!(at(&across, a), 1, "the first point is painted");
        assert_eq!(at(&across, b), 1, "the last point is painted");
        assert_eq!(at(&across, mid), 0, "nothing between the charts");
        // Within one chart the same drag joins the points: the check above
        // can fail.
        let within = drag(&proj, a, b, (ca, ca));
        assert_eq!(at(&within, mid), 1);
    }
}
