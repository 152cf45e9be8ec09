//! Relighting commands: a material's k_d, i_s and ρ, the detail cutoff σ,
//! the preview's lights (each drag one undo step), and landing an
//! automatic estimate as one step. Values are checked here, so the
//! document never holds a number a save would refuse.

use std::collections::BTreeMap;

use fvv_core::project::RelightSettings;
use fvv_core::relight::{Light, Lighting, MAX_LIGHTS, MaterialParams};

use super::history::Edit;
use super::{Changes, Command, Document, Merge};

/// Smallest and largest detail cutoff σ accepted, texels.
pub const SIGMA_RANGE: (f32, f32) = (0.5, 256.0);

/// An automatic estimate, ready to land in the document.
#[derive(Debug, Clone, PartialEq)]
pub struct EstimateResult {
    /// k_d, i_s and ρ per material id found in the labels.
    pub materials: BTreeMap<u8, MaterialParams>,
    /// The capture light's strengths the estimate used.
    pub capture: Lighting,
}

/// The parameters as stored: finite, k_d, i_s and ρ not negative.
fn checked_material(p: MaterialParams) -> Result<MaterialParams, String> {
    if !(p.kd.is_finite() && p.is.is_finite() && p.rho.is_finite()) {
        return Err(format!("material parameters must be finite numbers: {p:?}"));
    }
    Ok(MaterialParams {
        kd: p.kd.max(glam::Vec3::ZERO),
        is: p.is.max(0.0),
        rho: p.rho.max(0.0),
    })
}

/// The lights as stored: at most [`MAX_LIGHTS`], finite, unit directions,
/// strengths not negative.
fn checked_lighting(l: Lighting) -> Result<Lighting, String> {
    if l.lights.len() > MAX_LIGHTS {
        return Err(format!(
            "{} lights: the preview has room for {MAX_LIGHTS}",
            l.lights.len()
        ));
    }
    if !(l.ambient.is_finite() && l.diffuse.is_finite()) {
        return Err("light strengths must be finite numbers".into());
    }
    let lights = l
        .lights
        .iter()
        .map(|light| {
            // A unit direction is kept bit for bit: re-normalising it could
            // move it by an ulp, and an unchanged light would read as changed.
            let d = light.direction;
            let unit = d.is_finite() && (d.length_squared() - 1.0).abs() < 1e-6;
            let Some(direction) = (if unit { Some(d) } else { d.try_normalize() }) else {
                return Err(format!(
                    "a light needs a direction, not {}",
                    light.direction
                ));
            };
            if !light.strength.is_finite() {
                return Err("light strengths must be finite numbers".into());
            }
            Ok(Light {
                direction,
                strength: light.strength.max(0.0),
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    Ok(Lighting {
        ambient: l.ambient.max(0.0),
        diffuse: l.diffuse.max(0.0),
        lights,
    })
}

impl Document {
    /// A relighting command.
    pub(super) fn relight_command(&mut self, cmd: Command) -> Result<Changes, String> {
        match cmd {
            Command::SetMaterialParams(id, p) => {
                if self.material(id).is_none() {
                    return Err(format!("there is no material {id}"));
                }
                let p = checked_material(p)?;
                self.relight_edit(Some(Merge::Material(id)), |r| {
                    r.materials.insert(id, p);
                });
            }
            Command::SetSigma(sigma) => {
                if !sigma.is_finite() {
                    return Err(format!("the cutoff σ must be a number, not {sigma}"));
                }
                let sigma = sigma.clamp(SIGMA_RANGE.0, SIGMA_RANGE.1);
                self.relight_edit(Some(Merge::Sigma), |r| r.sigma = sigma);
            }
            Command::SetLighting(l) => {
                let l = checked_lighting(l)?;
                self.relight_edit(Some(Merge::Lighting), |r| r.lighting = l);
            }
            Command::EndGesture => self.merging = None,
            Command::ApplyEstimate(e) => {
                let capture = checked_lighting(e.capture)?;
                let mut materials = BTreeMap::new();
                for (id, p) in e.materials {
                    // A material deleted while the estimate ran gets nothing.
                    if self.material(id).is_some() {
                        materials.insert(id, checked_material(p)?);
                    }
                }
                self.relight_edit(None, |r| {
                    r.materials.extend(materials);
                    r.capture = Some(capture);
                });
            }
            // The other commands are dispatched to their own families.
            _ => {}
        }
        Ok(Changes::default())
    }

    /// Changes the relighting settings as one undo step, or, while `merge`
    /// names the gesture the top step belongs to, as part of that step.
    fn relight_edit(&mut self, merge: Option<Merge>, change: impl FnOnce(&mut RelightSettings)) {
        let before = self.data.relight.clone();
        change(&mut self.data.relight);
        if self.data.relight == before {
            return;
        }
        if merge.is_some()
            && self.merging == merge
            && let Some(Edit::Relight { after, .. }) = self.undo.last_mut()
        {
            **after = self.data.relight.clone();
            self.revision += 1;
            return;
        }
        let after = Box::new(self.data.relight.clone());
        self.push(Edit::Relight {
            before: Box::new(before),
            after,
        });
        self.merging = merge;
    }
}
