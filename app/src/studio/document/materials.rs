//! Material commands: add, rename, recolour, reorder, show, lock, delete (clearing its texels, undoably) and select.

use std::sync::Arc;

use fvv_core::labels::palette_colour;
use fvv_core::project::MaterialEntry;

use super::history::{Edit, edit_between};
use super::{Changes, Command, Document, Merge};

impl Document {
    /// A material command.
    pub(super) fn material_command(&mut self, cmd: Command) -> Result<Changes, String> {
        let mut ch = Changes::default();
        match cmd {
            Command::AddMaterial => {
                let Some(id) = (1..=255u8).find(|i| self.material(*i).is_none()) else {
                    return Err("all 255 material ids are in use".into());
                };
                let name = format!("material {id}");
                self.material_edit(|m| {
                    m.push(MaterialEntry {
                        id,
                        name,
                        colour: palette_colour(id),
                        visible: true,
                        locked: false,
                    });
                });
                self.selected = Some(id);
            }
            Command::Rename(id, name) => {
                let name = name.trim().to_string();
                if name.is_empty() {
                    return Err("a material needs a name".into());
                }
                self.material_edit(|ms| {
                    if let Some(m) = ms.iter_mut().find(|m| m.id == id) {
                        m.name = name;
                    }
                });
            }
            Command::Recolour(id, colour) => {
                // A colour picker drag sends many changes: they are one step.
                if self.merging == Some(Merge::Recolour(id))
                    && let Some(Edit::Materials { after, .. }) = self.undo.last_mut()
                {
                    for m in self.data.materials.iter_mut().chain(after.iter_mut()) {
                        if m.id == id {
                            m.colour = colour;
                        }
                    }
                    self.revision += 1;
                } else {
                    self.material_edit(|ms| {
                        if let Some(m) = ms.iter_mut().find(|m| m.id == id) {
                            m.colour = colour;
                        }
                    });
                    self.merging = Some(Merge::Recolour(id));
                }
                ch.all = true;
            }
            Command::Move(id, dir) => {
                self.material_edit(|ms| {
                    if let Some(i) = ms.iter().position(|m| m.id == id) {
                        let j = (i as i64 + i64::from(dir)).clamp(0, ms.len() as i64 - 1) as usize;
                        ms.swap(i, j);
                    }
                });
            }
            Command::SetVisible(id, v) => {
                self.material_edit(|ms| {
                    if let Some(m) = ms.iter_mut().find(|m| m.id == id) {
                        m.visible = v;
                    }
                });
                ch.all = true;
            }
            Command::SetLocked(id, v) => {
                self.material_edit(|ms| {
                    if let Some(m) = ms.iter_mut().find(|m| m.id == id) {
                        m.locked = v;
                    }
                });
            }
            Command::Delete(id) => {
                if self.material(id).is_some_and(|m| m.locked) {
                    return Err("unlock the material before deleting it".into());
                }
                let before = self.data.materials.clone();
                let name = self
                    .material(id)
                    .map(|m| m.name.clone())
                    .unwrap_or_default();
                self.data.materials.retain(|m| m.id != id);
                let mut cleared = Vec::new();
                let mut freed = 0usize;
                for (&f, (map, _)) in &mut self.data.labels {
                    let Some(first) = map.ids.iter().position(|&v| v == id) else {
                        continue;
                    };
                    let map = Arc::make_mut(map);
                    let snapshot = map.clone();
                    for v in &mut map.ids[first..] {
                        if *v == id {
                            *v = 0;
                            freed += 1;
                        }
                    }
                    cleared.push((f, edit_between(&snapshot, map)));
                }
                if freed > 0 {
                    let frames = cleared.len();
                    ch.notice = Some(format!(
                        "Deleted {name}: {freed} painted texel{} on {frames} frame{} are unlabelled now (Undo restores them)",
                        if freed == 1 { "" } else { "s" },
                        if frames == 1 { "" } else { "s" },
                    ));
                }
                let after = self.data.materials.clone();
                self.push(Edit::Materials {
                    before,
                    after,
                    cleared,
                });
                if self.selected == Some(id) {
                    self.selected = self.data.materials.first().map(|m| m.id);
                }
                ch.all = true;
            }
            Command::Select(id) if self.material(id).is_some() => {
                self.selected = Some(id);
            }
            // The other commands are dispatched to their own families.
            _ => {}
        }
        Ok(ch)
    }
}
