//! The timeline: frame slider, keyframe flags, propagation controls, and a strip of every frame coloured by the mIoU propagation expects of it over a plot of that and, where the scene has ground truth, the measured IoU.

use egui::{Color32, Pos2, Sense, Stroke as UiStroke, Vec2 as UiVec2};

use crate::studio::propagation::{PRESETS, preset_name};
use crate::studio::{AppCommand, Command, Open, StudioApp};

/// Side of the live preview beside the timeline, points.
const PREVIEW_SIDE: f32 = STRIP_H + 4.0 + PLOT_H;

/// Height of the timeline's per-frame strip, points.
const STRIP_H: f32 = 16.0;

/// Height of the confidence plot under it, points.
const PLOT_H: f32 = 56.0;

const KEY_COLOUR: Color32 = Color32::from_rgb(250, 200, 60);

/// Labelled frames that no propagation scored (a cleared keyframe).
const UNSCORED_COLOUR: Color32 = Color32::from_rgb(120, 160, 220);

const CONFIDENCE_LINE: Color32 = Color32::from_rgb(140, 190, 255);

const IOU_LINE: Color32 = Color32::from_rgb(110, 220, 130);

/// A propagated frame's expected mIoU as a colour, on a log scale of the
/// loss left (1 − expected mIoU): green up to 0.005, amber about 0.02, red
/// from 0.1. Most texels of a frame are sure, so the frames that need a
/// look differ in the second or third decimal.
fn confidence_colour(c: f32) -> Color32 {
    const RED: [f32; 3] = [215.0, 60.0, 50.0];
    const AMBER: [f32; 3] = [235.0, 175.0, 50.0];
    const GREEN: [f32; 3] = [70.0, 185.0, 90.0];
    let c = if c.is_finite() { c } else { 0.0 };
    let doubt = (1.0 - c).clamp(1e-6, 1.0).log10();
    let (worst, best) = (0.1f32.log10(), 0.005f32.log10());
    let t = ((doubt - worst) / (best - worst)).clamp(0.0, 1.0);
    let (a, b, u) = if t < 0.5 {
        (RED, AMBER, t * 2.0)
    } else {
        (AMBER, GREEN, t * 2.0 - 1.0)
    };
    let m = |i: usize| (a[i] + (b[i] - a[i]) * u).round() as u8;
    Color32::from_rgb(m(0), m(1), m(2))
}

/// The lower end of the plot's y axis: 1 minus a round span a little
/// wider than the lowest value's distance from 1.
fn plot_floor(lowest: f32) -> f32 {
    let need = (1.0 - lowest).max(0.0) * 1.25;
    let span = [0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0]
        .into_iter()
        .find(|&s| s >= need)
        .unwrap_or(1.0);
    1.0 - span
}

/// What the timeline shows of one frame.
struct FrameInfo {
    labelled: bool,
    key: bool,
    /// 1 on keyframes.
    confidence: Option<f32>,
    iou: Option<f32>,
    /// From the run in progress, not landed yet.
    pending: bool,
}

fn frame_info(o: &Open, f: usize) -> FrameInfo {
    let key = o.doc.is_keyframe(f);
    let labelled = o.doc.data.labels.contains_key(&f);
    let live = o
        .propagation
        .as_ref()
        .and_then(|r| r.live.get(&f))
        .filter(|_| !key);
    match live {
        Some(&(c, iou)) => FrameInfo {
            labelled,
            key,
            confidence: Some(c),
            iou,
            pending: true,
        },
        None => FrameInfo {
            labelled,
            key,
            confidence: if key {
                Some(1.0)
            } else {
                o.doc.data.confidence.get(&f).copied()
            },
            iou: o.doc.truth_iou.get(&f).copied(),
            pending: false,
        },
    }
}

/// The timeline: a cell per frame (keyframes tall and gold, propagated
/// frames coloured by confidence, unlabelled frames empty) over a plot of
/// confidence and, where the scene has ground truth, IoU. Clicking or
/// dragging picks a frame, which is returned.
fn timeline_strip(ui: &mut egui::Ui, o: &Open, width: f32) -> Option<usize> {
    let frames = o.seq.frames().max(1);
    let cur = o.doc.data.view.frame;
    let (rect, resp) = ui.allocate_exact_size(
        UiVec2::new(width, STRIP_H + 4.0 + PLOT_H),
        Sense::click_and_drag(),
    );
    resp.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Group, true, "Timeline"));
    let painter = ui.painter_at(rect);
    let strip = egui::Rect::from_min_size(rect.min, UiVec2::new(rect.width(), STRIP_H));
    let plot = egui::Rect::from_min_max(Pos2::new(rect.left(), strip.bottom() + 4.0), rect.max);
    let x = |f: usize| rect.left() + rect.width() * f as f32 / frames as f32;
    let centre = |f: usize| rect.left() + rect.width() * (f as f32 + 0.5) / frames as f32;
    let frame_at = |px: f32| {
        (((px - rect.left()) / rect.width().max(1.0) * frames as f32).floor() as i64)
            .clamp(0, frames as i64 - 1) as usize
    };
    let infos: Vec<FrameInfo> = (0..frames).map(|f| frame_info(o, f)).collect();

    painter.rect_filled(strip, 2.0, Color32::from_gray(40));
    let gap = if rect.width() / frames as f32 > 4.0 {
        0.5
    } else {
        0.0
    };
    for (f, info) in infos.iter().enumerate() {
        let colour = if info.key {
            KEY_COLOUR
        } else if let Some(c) = info.confidence {
            let c = confidence_colour(c);
            if info.pending {
                c.gamma_multiply(0.55)
            } else {
                c
            }
        } else if info.labelled {
            UNSCORED_COLOUR
        } else {
            continue;
        };
        let top = if info.key {
            strip.top()
        } else {
            strip.top() + 4.0
        };
        let cell = egui::Rect::from_min_max(
            Pos2::new(x(f) + gap, top),
            Pos2::new(x(f + 1) - gap, strip.bottom()),
        );
        painter.rect_filled(cell, 0.0, colour);
    }
    let cur_cell = egui::Rect::from_min_max(
        Pos2::new(x(cur), strip.top()),
        Pos2::new(x(cur + 1), strip.bottom()),
    );
    painter.rect_stroke(
        cur_cell,
        1.0,
        UiStroke::new(1.5, Color32::WHITE),
        egui::StrokeKind::Outside,
    );

    // The plot, scaled to the values shown.
    painter.rect_filled(plot, 2.0, Color32::from_gray(30));
    let lowest = infos
        .iter()
        .flat_map(|i| [i.confidence, i.iou])
        .flatten()
        .fold(1.0f32, f32::min);
    let lo = plot_floor(lowest);
    let y = |v: f32| plot.bottom() - 4.0 - (v - lo) / (1.0 - lo) * (plot.height() - 8.0);
    let small = egui::FontId::proportional(10.0);
    let digits = if 1.0 - lo < 0.1 { 2 } else { 1 };
    for v in [1.0, lo] {
        let label = format!("{v:.digits$}");
        painter.line_segment(
            [Pos2::new(plot.left(), y(v)), Pos2::new(plot.right(), y(v))],
            UiStroke::new(1.0, Color32::from_gray(55)),
        );
        painter.text(
            Pos2::new(plot.left() + 2.0, y(v)),
            egui::Align2::LEFT_CENTER,
            label,
            small.clone(),
            Color32::from_gray(140),
        );
    }
    let mut any_iou = false;
    for (values, colour) in [
        (
            infos.iter().map(|i| i.confidence).collect::<Vec<_>>(),
            CONFIDENCE_LINE,
        ),
        (infos.iter().map(|i| i.iou).collect(), IOU_LINE),
    ] {
        any_iou |= colour == IOU_LINE && values.iter().any(Option::is_some);
        for (f, v) in values.iter().enumerate() {
            let Some(v) = *v else { continue };
            let p = Pos2::new(centre(f), y(v.clamp(lo, 1.0)));
            if let Some(Some(n)) = values.get(f + 1) {
                painter.line_segment(
                    [p, Pos2::new(centre(f + 1), y(n.clamp(lo, 1.0)))],
                    UiStroke::new(1.5, colour),
                );
            }
            painter.circle_filled(p, 1.8, colour);
        }
    }
    // The legend sits in the plot's lower right corner on its own
    // backing, as the lines crowd the top when propagation is sure.
    let mut lx = plot.right() - 4.0;
    let legend: &[(&str, Color32)] = if any_iou {
        &[
            ("IoU vs ground truth", IOU_LINE),
            ("expected mIoU", CONFIDENCE_LINE),
        ]
    } else {
        &[("expected mIoU", CONFIDENCE_LINE)]
    };
    for (text, colour) in legend {
        let galley = painter.layout_no_wrap((*text).to_string(), small.clone(), *colour);
        let r = egui::Rect::from_min_size(
            Pos2::new(lx - galley.size().x, plot.bottom() - 3.0 - galley.size().y),
            galley.size(),
        );
        painter.rect_filled(r.expand(2.0), 2.0, Color32::from_black_alpha(170));
        painter.galley(r.min, galley, *colour);
        lx = r.left() - 10.0;
    }
    painter.line_segment(
        [
            Pos2::new(centre(cur), plot.top()),
            Pos2::new(centre(cur), plot.bottom()),
        ],
        UiStroke::new(1.0, Color32::from_white_alpha(120)),
    );

    let picked = if resp.clicked() || resp.dragged() {
        resp.interact_pointer_pos().map(|p| frame_at(p.x))
    } else {
        None
    };
    if let Some(p) = resp.hover_pos() {
        let f = frame_at(p.x);
        let i = &infos[f];
        let mut text = format!("Frame {f}");
        if i.key {
            text.push_str(" · keyframe");
        } else if let Some(c) = i.confidence {
            text.push_str(&format!(" · expected mIoU {c:.3}"));
        } else if i.labelled {
            text.push_str(" · labelled, not propagated");
        } else {
            text.push_str(" · no labels");
        }
        if let Some(v) = i.iou {
            text.push_str(&format!(" · IoU {v:.3}"));
        }
        if i.pending {
            text.push_str(" (propagating)");
        }
        resp.on_hover_text_at_pointer(text);
    }
    picked
}

impl StudioApp {
    pub(in crate::studio) fn timeline(&mut self, ui: &mut egui::Ui) {
        let Some(o) = &self.open else {
            return;
        };
        let frames = o.seq.frames();
        let cur = o.doc.data.view.frame;
        let now = ui.ctx().cumulative_frame_nr();
        let running = o.propagation.is_some();
        let mut cmds = Vec::new();
        let mut start = None;
        let mut cancel = false;
        let mut cancel_shown = false;
        // Fixed rows, so nothing moves under the pointer as frames change.
        ui.horizontal(|ui| {
            ui.label("Frame");
            let mut f = cur;
            let r = ui.add(
                egui::Slider::new(&mut f, 0..=frames.saturating_sub(1)).text("of the sequence"),
            );
            if r.changed() {
                cmds.push(Command::SetFrame(f));
            }
            let least = o
                .doc
                .data
                .confidence
                .iter()
                .min_by(|a, b| a.1.total_cmp(b.1))
                .map(|(&f, _)| f);
            if ui
                .add_enabled(least.is_some(), egui::Button::new("Least confident frame"))
                .on_hover_text("Jump to the propagated frame that most needs a look")
                .clicked()
                && let Some(f) = least
            {
                cmds.push(Command::SetFrame(f));
            }
            ui.separator();
            match o.doc.data.labels.get(&cur) {
                Some((_, true)) => {
                    ui.label("Keyframe");
                    if ui
                        .button("Clear keyframe")
                        .on_hover_text("The next propagation may then replace this frame's labels")
                        .clicked()
                    {
                        cmds.push(Command::SetKeyframe(cur, false));
                    }
                }
                Some((_, false)) => {
                    match o.doc.data.confidence.get(&cur) {
                        Some(c) => ui.label(format!("Propagated, expected mIoU {c:.3}")),
                        None => ui.label("Not a keyframe"),
                    };
                    if ui
                        .button("Make keyframe")
                        .on_hover_text("Keep these labels: propagation never changes a keyframe (painting a frame makes it one too)")
                        .clicked()
                    {
                        cmds.push(Command::SetKeyframe(cur, true));
                    }
                }
                None => match o.doc.damaged.get(&cur) {
                    Some(e) => {
                        ui.colored_label(Color32::from_rgb(235, 120, 60), "Damaged labels")
                            .on_hover_text(e);
                    }
                    None => {
                        ui.weak("No labels on this frame");
                    }
                },
            }
        });
        ui.horizontal(|ui| {
            ui.add_enabled_ui(!running, |ui| {
                egui::ComboBox::from_label("Preset")
                    .selected_text(preset_name(self.preset))
                    .show_ui(ui, |ui| {
                        for (p, name) in PRESETS {
                            ui.selectable_value(&mut self.preset, p, name);
                        }
                    })
                    .response
                    .on_hover_text("Fast is for a first look; Accurate follows boundaries best");
            });
            if ui
                .add_enabled(!running, egui::Button::new("Propagate all frames"))
                .on_hover_text(
                    "Carry the keyframes' labels to every other frame; keyframes are never changed",
                )
                .clicked()
            {
                start = Some(None);
            }
            if ui
                .add_enabled(!running, egui::Button::new("Propagate from this frame on"))
                .on_hover_text("Make this frame a keyframe and redo the frames after it")
                .clicked()
            {
                start = Some(Some(cur));
            }
            if let Some(run) = &o.propagation {
                let p = run.job.progress();
                ui.add(
                    egui::ProgressBar::new(p.fraction())
                        .desired_width(160.0)
                        .text(format!("Propagating {}/{}", p.done(), p.total())),
                );
                if run.cancelled {
                    ui.add_enabled(false, egui::Button::new("Cancelling…"));
                } else {
                    cancel_shown = run.cancel_shown_on.is_none();
                    if ui
                        .button("Cancel propagation")
                        .on_hover_text("Stop; the document stays as it is")
                        .clicked()
                    {
                        cancel = true;
                    }
                }
            }
        });
        ui.horizontal(|ui| {
            let w = ui.available_width() - PREVIEW_SIDE - ui.spacing().item_spacing.x;
            if let Some(f) = timeline_strip(ui, o, w.max(100.0)) {
                cmds.push(Command::SetFrame(f));
            }
            let (rect, resp) = ui.allocate_exact_size(UiVec2::splat(PREVIEW_SIDE), Sense::click());
            if let Some((f, tex)) = &o.preview {
                let painter = ui.painter_at(rect);
                painter.rect_filled(rect, 2.0, Color32::from_gray(30));
                let size = tex.size_vec2();
                let s = (rect.width() / size.x).min(rect.height() / size.y);
                let img = egui::Rect::from_center_size(rect.center(), size * s);
                painter.image(
                    tex.id(),
                    img,
                    egui::Rect::from_min_max(Pos2::ZERO, Pos2::new(1.0, 1.0)),
                    Color32::WHITE,
                );
                painter.text(
                    rect.left_bottom() + UiVec2::new(3.0, -2.0),
                    egui::Align2::LEFT_BOTTOM,
                    format!("{f}"),
                    egui::FontId::proportional(10.0),
                    Color32::WHITE,
                );
                if resp
                    .on_hover_text(format!(
                        "Frame {f} as propagation left it; click to go there"
                    ))
                    .clicked()
                {
                    cmds.push(Command::SetFrame(*f));
                }
            }
        });
        let note = o.propagation.as_ref().map_or_else(
            || o.truth_note.clone(),
            |r| crate::studio::propagation::mismatch_note(r.mismatch.as_ref()),
        );
        if let Some(note) = note {
            ui.weak(note);
        }
        self.queue.extend(cmds.into_iter().map(AppCommand::from));
        if cancel_shown && let Some(run) = self.open.as_mut().and_then(|o| o.propagation.as_mut()) {
            run.cancel_shown_on = Some(now);
        }
        if cancel {
            self.push(AppCommand::CancelPropagation);
        }
        if let Some(from) = start {
            self.push(AppCommand::Propagate(from));
        }
    }
}
