//! The 3D view: the frame's mesh with the label overlay, orbit and dolly, and painting on the surface.

use egui::{Color32, PointerButton, Sense};
use glam::Vec2;

use crate::studio::panels::canvas::Surface;
use fvv_core::raster::pick;

use crate::studio::view3d::{self, MeshCallback};
use crate::studio::{StudioApp, Tool};

impl StudioApp {
    pub(in crate::studio) fn view_3d(&mut self, ui: &mut egui::Ui, rect: egui::Rect) {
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
        let paint_here = self.paint_in_3d && !matches!(self.tool, Tool::Polygon);
        if resp.dragged_by(PointerButton::Secondary)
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
        if paint_here && let Some(o) = &self.open {
            let (pressed, down, released, pos) = ui.input(|i| {
                (
                    i.pointer.primary_pressed(),
                    i.pointer.primary_down(),
                    i.pointer.primary_released(),
                    i.pointer.interact_pos(),
                )
            });
            let texel = pos.filter(|p| rect.contains(*p)).and_then(|p| {
                let (x, y) = ((p.x - rect.left()) * ppp, (p.y - rect.top()) * ppp);
                let (_, positions) = o.positions.as_ref()?;
                let topo = &o.seq.scene().topology;
                let (t, b, _) = pick(&cam, positions, &topo.tris, x, y)?;
                let tu = topo.tri_uvs.get(t as usize)?;
                let uv = topo.uvs[tu[0] as usize] * b[0]
                    + topo.uvs[tu[1] as usize] * b[1]
                    + topo.uvs[tu[2] as usize] * b[2];
                let s = o.doc.data.uv_size as f32;
                Some(Vec2::new(uv.x * s, (1.0 - uv.y) * s))
            });
            self.tool_input(
                Surface::View3d,
                resp.hovered(),
                pressed,
                down,
                released,
                false,
                texel,
            );
        }
        let cb = MeshCallback {
            uniforms: view3d::uniforms_for(&cam, self.orbit.target),
            size,
            pending: self.pending3d.clone(),
        };
        painter.add(egui_wgpu::Callback::new_paint_callback(rect, cb));
    }
}
