//! Painting commands: brush, eraser and snap strokes (one undo step each, the pen lifted across seams), flood fill and polygon fill.

use std::sync::Arc;

use image::RgbaImage;

use fvv_core::paint::{BrushMode, BrushParams, Stroke, fill_polygon, flood_fill};

use super::{Changes, Command, Document, Tool};

impl Document {
    /// A painting command on the current frame.
    pub(super) fn paint_command(
        &mut self,
        cmd: Command,
        guide: Option<&RgbaImage>,
    ) -> Result<Changes, String> {
        let mut ch = Changes::default();
        match cmd {
            Command::StrokeBegin(tool, p) => {
                let (material, mode) = match tool {
                    Tool::Eraser => (0, BrushMode::Erase),
                    Tool::Brush | Tool::Snap => {
                        let Some(id) = self.selected else {
                            return Err("add a material before painting".into());
                        };
                        if self.material(id).is_some_and(|m| m.locked) {
                            return Err("the selected material is locked".into());
                        }
                        let mode = if tool == Tool::Snap {
                            if guide.is_none() {
                                return Err("the edge-snapping brush needs the texture layer, which is still being built".into());
                            }
                            BrushMode::Snap {
                                tolerance: self.data.settings.snap_tolerance,
                            }
                        } else {
                            BrushMode::Paint
                        };
                        (id, mode)
                    }
                    Tool::Fill | Tool::Polygon => return Err("not a brush tool".into()),
                };
                let params = BrushParams {
                    radius: self.data.settings.brush_radius,
                    hardness: self.data.settings.brush_hardness,
                    ..BrushParams::default()
                };
                let locks = self.locks();
                let (f, created) = self.map_for_edit();
                let Some((map, _)) = self.data.labels.get_mut(&f) else {
                    return Err("no label map".into());
                };
                let map = Arc::make_mut(map);
                let mut stroke =
                    Stroke::begin(map, material, params, mode).map_err(|e| e.to_string())?;
                ch.texels = stroke
                    .add_point(map, &locks, guide, p)
                    .map_err(|e| e.to_string())?;
                self.stroke = Some((f, stroke, created));
            }
            Command::StrokeTo(p) => {
                let locks = self.locks();
                if let Some((f, stroke, _)) = &mut self.stroke
                    && let Some((map, _)) = self.data.labels.get_mut(f)
                {
                    ch.texels = stroke
                        .add_point(Arc::make_mut(map), &locks, guide, p)
                        .map_err(|e| e.to_string())?;
                }
            }
            Command::StrokeLift => {
                if let Some((_, stroke, _)) = &mut self.stroke {
                    stroke.lift();
                }
            }
            Command::StrokeEnd => {
                if let Some((f, stroke, created)) = self.stroke.take()
                    && let Some((map, _)) = self.data.labels.get(&f)
                {
                    let edit = stroke.finish(map);
                    self.finish_edit(f, edit, created);
                }
            }
            Command::Fill(p) => {
                let Some(id) = self.selected else {
                    return Err("add a material before filling".into());
                };
                let Some(guide) = guide else {
                    return Err(
                        "flood fill needs the texture layer, which is still being built".into(),
                    );
                };
                if p.x < 0.0
                    || p.y < 0.0
                    || p.x >= self.data.uv_size as f32
                    || p.y >= self.data.uv_size as f32
                {
                    return Ok(ch);
                }
                let locks = self.locks();
                let tolerance = self.data.settings.fill_tolerance;
                let (f, created) = self.map_for_edit();
                let Some((map, _)) = self.data.labels.get_mut(&f) else {
                    return Err("no label map".into());
                };
                let edit = flood_fill(
                    Arc::make_mut(map),
                    guide,
                    (p.x as u32, p.y as u32),
                    tolerance,
                    id,
                    &locks,
                )
                .map_err(|e| e.to_string())?;
                ch.texels = edit.rect;
                self.finish_edit(f, edit, created);
            }
            Command::Polygon(points) => {
                let Some(id) = self.selected else {
                    return Err("add a material before filling".into());
                };
                let locks = self.locks();
                let (f, created) = self.map_for_edit();
                let Some((map, _)) = self.data.labels.get_mut(&f) else {
                    return Err("no label map".into());
                };
                let edit = fill_polygon(Arc::make_mut(map), &points, id, &locks)
                    .map_err(|e| e.to_string())?;
                ch.texels = edit.rect;
                self.finish_edit(f, edit, created);
            }
            // The other commands are dispatched to their own families.
            _ => {}
        }
        Ok(ch)
    }
}
