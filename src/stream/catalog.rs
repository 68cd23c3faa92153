use std::collections::BTreeMap;
use std::sync::Arc;

use crate::filter::Model;
use crate::modelfile::{self, ModelFile, ModelFileError, ModelKind};

/// A served model and the version streams are bound to: the CRC-32 of its encoded file, so a
/// replaced model (same name, new weights) is told apart from the one a snapshot was made with.
#[derive(Debug)]
pub struct CatalogModel {
    pub model: Model,
    /// What its file says the model is for.
    pub kind: ModelKind,
    pub version: String,
}

/// The models a server offers, by name. Immutable once built.
#[derive(Debug, Default)]
pub struct Catalog {
    models: BTreeMap<String, Arc<CatalogModel>>,
}

impl Catalog {
    pub fn new(models: Vec<ModelFile>) -> Result<Self, ModelFileError> {
        let mut catalog = Catalog::default();
        for file in models {
            let version = format!("{:08x}", crc32fast::hash(&modelfile::encode(&file)?));
            let ModelFile { kind, model } = file;
            catalog.models.insert(model.name().to_string(), Arc::new(CatalogModel { model, kind, version }));
        }
        Ok(catalog)
    }

    pub fn get(&self, name: &str) -> Option<&Arc<CatalogModel>> {
        self.models.get(name)
    }

    /// In name order.
    pub fn iter(&self) -> impl Iterator<Item = &Arc<CatalogModel>> {
        self.models.values()
    }

    pub fn len(&self) -> usize {
        self.models.len()
    }

    pub fn is_empty(&self) -> bool {
        self.models.is_empty()
    }
}
