//! The UV canvas: the current frame's top layer with the labels over it; zoom, pan and the painting tools.

use egui::{Color32, Key, PointerButton, Pos2, Sense, Stroke as UiStroke};
use glam::Vec2;

use crate::studio::{AppCommand, Command, StudioApp, Tool};

/// Where a stroke started, so it continues in the same view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Surface {
    Canvas,
    View3d,
}

/// The UV canvas's view transform: `screen = centre + (texel − pan)·zoom`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CanvasView {
    /// Screen points per texel.
    pub zoom: f32,
    /// Texel position shown at the canvas centre.
    pub pan: Vec2,
    /// The canvas rectangle of the last frame.
    pub rect: egui::Rect,
}

impl CanvasView {
    /// Screen position of a texel position.
    #[must_use]
    pub fn to_screen(&self, t: Vec2) -> Pos2 {
        let c = self.rect.center();
        Pos2::new(
            c.x + (t.x - self.pan.x) * self.zoom,
            c.y + (t.y - self.pan.y) * self.zoom,
        )
    }

    /// Texel position under a screen position.
    #[must_use]
    pub fn to_texel(&self, p: Pos2) -> Vec2 {
        let c = self.rect.center();
        Vec2::new(
            (p.x - c.x) / self.zoom + self.pan.x,
            (p.y - c.y) / self.zoom + self.pan.y,
        )
    }

    pub(in crate::studio) fn fit(&mut self, size: u32) {
        let s = self.rect.width().min(self.rect.height()).max(1.0);
        self.zoom = 0.95 * s / size.max(1) as f32;
        self.pan = Vec2::splat(size as f32 * 0.5);
    }
}

impl StudioApp {
    pub(in crate::studio) fn uv_canvas(&mut self, ui: &mut egui::Ui, rect: egui::Rect) {
        let resp = ui.interact(rect, egui::Id::unique("uv-canvas"), Sense::click_and_drag());
        self.canvas.rect = rect;
        let Some(o) = &self.open else {
            if let Some((project, typed)) = &mut self.relocate {
                let mut go = None;
                let area = egui::Rect::from_center_size(rect.center(), egui::vec2(460.0, 90.0));
                ui.scope_builder(egui::UiBuilder::new().max_rect(area), |ui| {
                    ui.label(format!(
                        "The scene of {} is not where the project says. Its new folder:",
                        project.display()
                    ));
                    ui.horizontal(|ui| {
                        ui.add(
                            egui::TextEdit::singleline(typed)
                                .hint_text("path to the scene folder")
                                .desired_width(320.0),
                        );
                        if ui.button("Use this scene").clicked() && !typed.trim().is_empty() {
                            go = Some(std::path::PathBuf::from(typed.trim()));
                        }
                    });
                });
                if let Some(p) = go {
                    self.push(AppCommand::Relocate(p));
                }
                return;
            }
            let area = egui::Rect::from_center_size(rect.center(), egui::vec2(260.0, 60.0));
            let mut open = false;
            ui.scope_builder(egui::UiBuilder::new().max_rect(area), |ui| {
                ui.vertical_centered(|ui| {
                    ui.label(egui::RichText::new("Open a scene or project").color(Color32::GRAY));
                    open = ui.button("Open…").clicked();
                });
            });
            if open {
                self.push(AppCommand::OpenDialog);
            }
            return;
        };
        let size = o.doc.data.uv_size;
        if self.fit_pending {
            self.canvas.fit(size);
            self.fit_pending = false;
        }
        // Navigation: wheel zooms about the cursor, middle or space drag pans.
        let (scroll, hover, space) = ui.input(|i| {
            (
                i.smooth_scroll_delta.y,
                i.pointer.hover_pos(),
                i.key_down(Key::Space),
            )
        });
        if resp.hovered()
            && scroll != 0.0
            && let Some(h) = hover
        {
            let t = self.canvas.to_texel(h);
            self.canvas.zoom = (self.canvas.zoom * (scroll * 0.002).exp()).clamp(0.02, 64.0);
            let c = rect.center();
            self.canvas.pan = t - Vec2::new(h.x - c.x, h.y - c.y) / self.canvas.zoom;
        }
        if resp.dragged_by(PointerButton::Middle)
            || (space && resp.dragged_by(PointerButton::Primary))
        {
            let d = resp.drag_delta();
            self.canvas.pan -= Vec2::new(d.x, d.y) / self.canvas.zoom;
        }
        let painter = ui.painter_at(rect);
        painter.rect_filled(rect, 0.0, Color32::from_gray(28));
        let r = egui::Rect::from_min_max(
            self.canvas.to_screen(Vec2::ZERO),
            self.canvas.to_screen(Vec2::splat(size as f32)),
        );
        painter.rect_filled(r, 0.0, Color32::from_gray(60));
        if let Some(t) = &o.texture {
            painter.image(
                t.id(),
                r,
                egui::Rect::from_min_max(Pos2::ZERO, Pos2::new(1.0, 1.0)),
                Color32::WHITE,
            );
        }
        if !space {
            let (pressed, down, released, pos, double) = ui.input(|i| {
                (
                    i.pointer.primary_pressed(),
                    i.pointer.primary_down(),
                    i.pointer.primary_released(),
                    i.pointer.interact_pos(),
                    i.pointer.button_double_clicked(PointerButton::Primary),
                )
            });
            let texel = pos.map(|p| self.canvas.to_texel(p));
            self.tool_input(
                Surface::Canvas,
                resp.hovered() || resp.is_pointer_button_down_on(),
                pressed,
                down,
                released,
                double,
                texel,
            );
        }
        // Brush outline and polygon in progress.
        if let Some(h) = hover
            && rect.contains(h)
            && matches!(self.tool, Tool::Brush | Tool::Eraser | Tool::Snap)
            && let Some(o) = &self.open
        {
            painter.circle_stroke(
                h,
                o.doc.data.settings.brush_radius * self.canvas.zoom,
                UiStroke::new(1.0, Color32::WHITE),
            );
        }
        if !self.polygon.is_empty() {
            let pts: Vec<Pos2> = self
                .polygon
                .iter()
                .map(|p| self.canvas.to_screen(*p))
                .collect();
            painter.add(egui::Shape::line(pts, UiStroke::new(1.5, Color32::YELLOW)));
        }
    }

    /// Turns pointer input on a view into commands for the active tool.
    #[allow(clippy::too_many_arguments, reason = "the pointer state of one frame")]
    pub(in crate::studio) fn tool_input(
        &mut self,
        surface: Surface,
        over: bool,
        pressed: bool,
        down: bool,
        released: bool,
        double: bool,
        texel: Option<Vec2>,
    ) {
        match self.tool {
            Tool::Brush | Tool::Eraser | Tool::Snap => {
                if pressed
                    && over
                    && self.stroke_on.is_none()
                    && let Some(t) = texel
                {
                    self.push(Command::StrokeBegin(self.tool, t));
                    self.stroke_on = Some(surface);
                } else if self.stroke_on == Some(surface) {
                    if down && let Some(t) = texel {
                        self.push(Command::StrokeTo(t));
                    }
                    if released || !down {
                        self.push(Command::StrokeEnd);
                        self.stroke_on = None;
                    }
                }
            }
            Tool::Fill => {
                if pressed
                    && over
                    && let Some(t) = texel
                {
                    self.push(Command::Fill(t));
                }
            }
            Tool::Polygon => {
                if double && self.polygon.len() >= 3 {
                    let points = std::mem::take(&mut self.polygon);
                    self.push(Command::Polygon(points));
                    self.lasso = false;
                    return;
                }
                if pressed
                    && over
                    && let Some(t) = texel
                {
                    self.polygon.push(t);
                    self.lasso = true;
                    self.stroke_on = Some(surface);
                } else if self.stroke_on == Some(surface) && self.lasso {
                    // Dragging draws a lasso; a click only adds a corner.
                    if down
                        && let (Some(t), Some(last)) = (texel, self.polygon.last())
                        && t.distance(*last) > 1.5
                    {
                        self.polygon.push(t);
                    }
                    if released || !down {
                        self.stroke_on = None;
                        if self.polygon.len() >= 8 {
                            let points = std::mem::take(&mut self.polygon);
                            self.push(Command::Polygon(points));
                        }
                        self.lasso = false;
                    }
                }
            }
        }
    }
}
