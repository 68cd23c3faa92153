//! The models that ship inside the binary, and extra or replacement ones from a folder.
//!
//! Each built-in model is a `models/<name>.model` file written by `expectd train` with a fixed
//! seed and embedded at compile time. To add one, train it and add a line to [`BUILTIN`].

use std::path::Path;

use crate::modelfile::{self, ModelFile, ModelFileError};

/// A model that ships inside the binary.
pub struct Builtin {
    pub file: &'static str,
    /// The `expectd train` arguments (before `--seed 1 --out FILE`) that make it.
    pub train: &'static [&'static str],
    /// The encoded model file.
    pub bytes: &'static [u8],
}

pub const BUILTIN: &[Builtin] = &[
    Builtin { file: "cross.model", train: &["cross"], bytes: include_bytes!("../models/cross.model") },
    Builtin { file: "hand.model", train: &["hand"], bytes: include_bytes!("../models/hand.model") },
    Builtin { file: "hands.model", train: &["hand", "--hand", "both"], bytes: include_bytes!("../models/hands.model") },
    Builtin { file: "lane.model", train: &["lane"], bytes: include_bytes!("../models/lane.model") },
    Builtin { file: "wafer.model", train: &["wafer"], bytes: include_bytes!("../models/wafer.model") },
];

/// The built-in models, decoded and validated.
pub fn builtin_models() -> Result<Vec<ModelFile>, ModelFileError> {
    BUILTIN.iter().map(|b| modelfile::decode(b.bytes)).collect()
}

/// Every `*.model` file in `dir`, in file-name order.
pub fn load_dir(dir: &Path) -> Result<Vec<ModelFile>, ModelFileError> {
    let io = |source| ModelFileError::Io { path: dir.display().to_string(), source };
    let mut paths: Vec<_> = std::fs::read_dir(dir)
        .map_err(io)?
        .map(|entry| entry.map(|e| e.path()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(io)?
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "model") && p.is_file())
        .collect();
    paths.sort();
    paths.iter().map(|p| modelfile::load(p)).collect()
}

/// The built-in models, then those in `dir` (if any); a model from `dir` replaces a built-in
/// one of the same name.
pub fn models(dir: Option<&Path>) -> Result<Vec<ModelFile>, ModelFileError> {
    let mut models = builtin_models()?;
    for file in dir.map(load_dir).transpose()?.unwrap_or_default() {
        match models.iter_mut().find(|m| m.model.name() == file.model.name()) {
            Some(existing) => *existing = file,
            None => models.push(file),
        }
    }
    Ok(models)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::{Input, Model};

    #[test]
    fn every_builtin_model_decodes_and_is_named_for_its_file() {
        let models = builtin_models().expect("built-in models decode");
        for (builtin, file) in BUILTIN.iter().zip(&models) {
            assert_eq!(format!("{}.model", file.model.name()), builtin.file);
        }
    }

    #[test]
    fn a_model_from_the_folder_replaces_the_builtin_of_the_same_name() {
        let dir = tempfile::tempdir().expect("temp dir");
        let ModelFile { kind, model } = builtin_models().expect("decode").remove(0);
        let (name, input, role) = model.into_parts();
        let mut background = input.background().to_vec();
        background[0] = 0.123;
        let input = Input::new(input.shape(), input.range(), background).expect("input");
        let mine = Model::new(name.clone(), input, role).expect("model");
        modelfile::save(&ModelFile { kind, model: mine.clone() }, &dir.path().join("mine.model")).expect("save");
        let (_, input, role) = mine.into_parts();
        let other = Model::new("other", input, role).expect("model");
        modelfile::save(&ModelFile { kind, model: other }, &dir.path().join("other.model")).expect("save");
        std::fs::write(dir.path().join("notes.txt"), "ignored").expect("write");
        let all = models(Some(dir.path())).expect("load");
        assert_eq!(all.len(), BUILTIN.len() + 1);
        assert_eq!(all.iter().find(|f| f.model.name() == name).map(|f| f.model.background()[0]), Some(0.123));
        assert!(load_dir(&dir.path().join("missing")).is_err());
    }
}
