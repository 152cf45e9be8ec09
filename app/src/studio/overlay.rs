//! The label overlay shown in both views: recomposed where the document
//! changed, whole when the frame or the palette did, and handed to the UV
//! canvas's texture and the 3D view.

use std::sync::Arc;

use fvv_core::paint::{Rect, compose_overlay};

use super::{StudioApp, view3d};

impl StudioApp {
    /// Recomposes what changed of the overlay and hands it to both views.
    pub(super) fn refresh_overlay(&mut self, ctx: &egui::Context) {
        let Some(o) = &mut self.open else {
            return;
        };
        let frame = o.doc.data.view.frame;
        let guide = o
            .tops
            .get(frame)
            .and_then(Option::as_ref)
            .map_or(&o.empty_guide, |g| g.as_ref());
        let labels = o.doc.current_labels().unwrap_or(&o.empty_labels);
        let (colours, visible) = o.doc.palette();
        let opacity = o.doc.data.settings.overlay_opacity;
        let to_view = o.relight.mode == super::relight::ViewMode::Captured;
        let size = o.overlay.width();
        let full = Rect::full(size, size);
        let whole = o.overlay_frame != Some(frame) || o.texture.is_none();
        let r = if whole {
            full
        } else {
            clamp_rect(o.dirty, size)
        };
        o.dirty = Rect::empty();
        if !r.is_empty() {
            if let Err(e) = compose_overlay(
                &mut o.overlay,
                guide,
                labels,
                &colours,
                &visible,
                opacity,
                r,
            ) {
                self.message = Some(e.to_string());
                return;
            }
            if self.show_doubt
                && let Some(d) = o.doubt.get(&frame)
            {
                tint_doubt(&mut o.overlay, d, r);
            }
            if whole {
                let img = egui::ColorImage::from_rgba_unmultiplied(
                    [size as usize, size as usize],
                    o.overlay.as_raw(),
                );
                match &mut o.texture {
                    Some(t) => t.set(img, egui::TextureOptions::NEAREST),
                    None => {
                        o.texture =
                            Some(ctx.load_texture("uv-overlay", img, egui::TextureOptions::NEAREST))
                    }
                }
                // In the other view modes the 3D view shows their texture.
                if to_view && let Ok(mut p) = self.pending3d.lock() {
                    p.overlay = Some(Arc::new(o.overlay.clone()));
                }
                o.overlay_frame = Some(frame);
            } else {
                let raw = o.overlay.as_raw();
                let mut bytes = Vec::with_capacity(r.area() * 4);
                for y in r.y0..r.y1 {
                    let start = ((y * size + r.x0) * 4) as usize;
                    bytes.extend_from_slice(&raw[start..start + (r.width() * 4) as usize]);
                }
                if let Some(t) = &mut o.texture {
                    let img = egui::ColorImage::from_rgba_unmultiplied(
                        [r.width() as usize, r.height() as usize],
                        &bytes,
                    );
                    t.set_partial(
                        [r.x0 as usize, r.y0 as usize],
                        img,
                        egui::TextureOptions::NEAREST,
                    );
                }
                if to_view && let Ok(mut p) = self.pending3d.lock() {
                    p.patches.push((r, bytes));
                }
            }
        }
        // Geometry for the 3D view follows the frame.
        if o.positions.as_ref().is_none_or(|(f, _)| *f != frame) {
            match o.seq.positions(frame) {
                Ok(pos) => {
                    let v = view3d::vertices(&o.seq.scene().topology, &pos);
                    if let Ok(mut p) = self.pending3d.lock() {
                        p.vertices = Some(Arc::new(v));
                    }
                    o.positions = Some((frame, pos));
                }
                Err(e) => {
                    self.message = Some(e.to_string());
                    o.positions = Some((frame, Vec::new()));
                }
            }
        }
    }
}

/// Where propagation doubted a texel, blends the overlay towards magenta
/// by the doubt (twice it, so a texel at even odds shows fully), inside
/// `r`.
pub(super) fn tint_doubt(overlay: &mut image::RgbaImage, doubt: &[(u32, u8)], r: Rect) {
    let w = overlay.width();
    for &(i, d) in doubt {
        let (x, y) = (i % w, i / w);
        if x < r.x0 || x >= r.x1 || y < r.y0 || y >= r.y1 || y >= overlay.height() {
            continue;
        }
        let t = (2.0 * f32::from(d) / 255.0).min(1.0);
        let p = overlay.get_pixel_mut(x, y);
        for (c, m) in p.0.iter_mut().zip([255.0f32, 0.0, 255.0]) {
            *c = (f32::from(*c) * (1.0 - t) + m * t).round() as u8;
        }
        p.0[3] = p.0[3].max((255.0 * t) as u8);
    }
}

fn clamp_rect(r: Rect, size: u32) -> Rect {
    r.intersect(Rect::full(size, size))
}
