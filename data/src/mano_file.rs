//! Loading the MANO model files (`MANO_RIGHT.pkl` / `MANO_LEFT.pkl` from the registration-only
//! MANO release, or an already-converted `.npz` with the same keys) into [`ManoArrays`].

use crate::DataError;
use crate::array::Array;
use crate::npz::Npz;
use crate::pickle;
use stablehand_geometry::mano::{ManoArrays, ManoHands, ManoModel, fix_left_shapedirs};
use std::path::Path;

/// Read a model file by extension (`.pkl` or `.npz`).
pub fn read_mano(path: &Path) -> Result<ManoArrays, DataError> {
    let bytes = crate::read_file(path)?;
    let name = path.display().to_string();
    match path.extension().and_then(|e| e.to_str()) {
        Some("npz") => from_npz(&Npz::from_bytes(&bytes, &name)?),
        _ => from_pickle(&bytes, &name),
    }
}

/// Both hands from a directory holding `MANO_LEFT.*` and `MANO_RIGHT.*`, with the left-hand
/// shapedirs fix applied when `patch_left` (it is refused if the quirk is absent).
pub fn read_mano_hands(
    dir: &Path,
    flat_hand_mean: bool,
    patch_left: bool,
) -> Result<ManoHands, DataError> {
    let find = |side: &str| -> Result<std::path::PathBuf, DataError> {
        ["pkl", "npz"]
            .iter()
            .map(|ext| dir.join(format!("MANO_{side}.{ext}")))
            .find(|p| p.exists())
            .ok_or_else(|| DataError::Format {
                file: dir.display().to_string(),
                why: format!("no MANO_{side}.pkl or MANO_{side}.npz in this directory"),
            })
    };
    let right = read_mano(&find("RIGHT")?)?;
    let left_path = find("LEFT")?;
    let mut left = read_mano(&left_path)?;
    let model = |a, f: &str| {
        ManoModel::new(a, flat_hand_mean).map_err(|e| DataError::Format {
            file: f.into(),
            why: e.to_string(),
        })
    };
    if patch_left {
        fix_left_shapedirs(&mut left, &right).map_err(|e| DataError::Format {
            file: left_path.display().to_string(),
            why: e.to_string(),
        })?;
    }
    Ok(ManoHands {
        left: model(left, "MANO_LEFT")?,
        right: model(right, "MANO_RIGHT")?,
    })
}

/// Parse a MANO pickle (Python 2 or 3, protocol ≤ 5).
pub fn from_pickle(bytes: &[u8], name: &str) -> Result<ManoArrays, DataError> {
    let root = pickle::load(bytes).map_err(|why| DataError::Format {
        file: name.into(),
        why,
    })?;
    let keys = root.keys();
    let get = |key: &str| -> Result<Array, DataError> {
        let v = root.get(key).ok_or_else(|| DataError::MissingKey {
            file: name.into(),
            key: key.into(),
        })?;
        v.to_array().map_err(|why| DataError::Field {
            file: name.into(),
            key: key.into(),
            why,
        })
    };
    if keys.is_empty() {
        return Err(DataError::Format {
            file: name.into(),
            why: "pickle does not hold a dict".into(),
        });
    }
    assemble(get, name)
}

/// Parse an `.npz` with the pickle's keys.
pub fn from_npz(npz: &Npz) -> Result<ManoArrays, DataError> {
    assemble(|k| npz.get(k).cloned(), &npz.file)
}

fn assemble(
    get: impl Fn(&str) -> Result<Array, DataError>,
    file: &str,
) -> Result<ManoArrays, DataError> {
    let field = |key: &str, why: String| DataError::Field {
        file: file.into(),
        key: key.into(),
        why,
    };
    let numbers = |key: &str, dims: usize| -> Result<(Vec<usize>, Vec<f64>), DataError> {
        let a = get(key)?;
        if a.shape.len() != dims {
            return Err(field(
                key,
                format!("expected {dims}-D, got shape {:?}", a.shape),
            ));
        }
        let v = a
            .as_f64()
            .ok_or_else(|| field(key, "expected numbers".into()))?
            .to_vec();
        Ok((a.shape, v))
    };
    let (vt_shape, v_template) = numbers("v_template", 2)?;
    let nv = vt_shape[0];
    if vt_shape[1] != 3 {
        return Err(field(
            "v_template",
            format!("expected [V, 3], got {vt_shape:?}"),
        ));
    }
    let (sd_shape, shapedirs) = numbers("shapedirs", 3)?;
    if sd_shape[..2] != [nv, 3] {
        return Err(field(
            "shapedirs",
            format!("expected [{nv}, 3, B], got {sd_shape:?}"),
        ));
    }
    let (_, posedirs) = numbers("posedirs", 3)?;
    let (jr_shape, j_regressor) = numbers("J_regressor", 2)?;
    if jr_shape != [16, nv] {
        return Err(field(
            "J_regressor",
            format!("expected [16, {nv}], got {jr_shape:?}"),
        ));
    }
    let (_, weights) = numbers("weights", 2)?;
    let (kt_shape, kintree) = numbers("kintree_table", 2)?;
    if kt_shape.first() != Some(&2) {
        return Err(field(
            "kintree_table",
            format!("expected [2, 16], got {kt_shape:?}"),
        ));
    }
    let parents = kintree[..kt_shape[1]].iter().map(|&p| p as i64).collect();
    let (_, hands_components) = numbers("hands_components", 2)?;
    let (_, hands_mean) = numbers("hands_mean", 1)?;
    Ok(ManoArrays {
        v_template,
        shapedirs,
        posedirs,
        j_regressor,
        weights,
        parents,
        hands_components,
        hands_mean,
        num_vertices: nv,
        num_betas: sd_shape[2],
    })
}
