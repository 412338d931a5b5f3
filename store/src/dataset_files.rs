//! What a stage reads of a dataset's files, as a digest: one listing of the scene's folder,
//! each object's key, size and ETag (a local store's ETag changes with the file's inode,
//! modification time and size; an S3 one with its content), hashed per stage. The plan puts
//! the digests in the stages' cache keys ([`nrgs_schemas::plan::SceneFiles`]), so a replaced
//! input is a new artifact instead of a stale cache hit, and a worker refuses to run a job
//! whose files changed after it was planned.

use crate::{Store, StoreError};
use nrgs_schemas::artifact::{
    DatasetFile, dataset_file_key, dataset_files_digest, text_embeddings_key,
};
use nrgs_schemas::plan::SceneFiles;
use nrgs_schemas::{DatasetName, SceneName, Stage};
use object_store::ObjectMeta;

/// The stage that reads a file of the scene's folder, by its path inside the folder.
fn reader(relative: &str) -> Stage {
    if relative.starts_with("language_features/") {
        Stage::Lift
    } else if relative.starts_with("label/") {
        Stage::Evaluate
    } else {
        Stage::Ingest
    }
}

/// A listed object as a [`DatasetFile`]: its path, size and ETag (or the modification time
/// where the store has no ETag).
fn dataset_file(path: &str, object: &ObjectMeta) -> DatasetFile {
    let version = object
        .e_tag
        .clone()
        .unwrap_or_else(|| object.last_modified.timestamp_millis().to_string());
    DatasetFile {
        path: path.to_string(),
        size_bytes: object.size,
        version,
    }
}

/// The dataset files each stage of a scene reads, in the store's listing order.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SceneListing {
    /// `point_cloud.ply`, `cameras.json`, `sparse/`, `test.txt` and the rest of the scene's
    /// folder but its features and labels.
    pub ingest: Vec<DatasetFile>,
    /// `language_features/`.
    pub lift: Vec<DatasetFile>,
    /// `label/` and the dataset's `text_embeddings.parquet`.
    pub evaluate: Vec<DatasetFile>,
}

impl SceneListing {
    /// The files a stage reads; none for a stage that reads no dataset file.
    pub fn of_stage(&self, stage: Stage) -> &[DatasetFile] {
        match stage {
            Stage::Ingest => &self.ingest,
            Stage::Lift => &self.lift,
            Stage::Evaluate => &self.evaluate,
            Stage::Synth | Stage::Regularize => &[],
        }
    }

    /// Their digests, as the cache keys hold them.
    pub fn digests(&self) -> SceneFiles {
        SceneFiles {
            ingest: Some(dataset_files_digest(&self.ingest)),
            lift: Some(dataset_files_digest(&self.lift)),
            evaluate: Some(dataset_files_digest(&self.evaluate)),
        }
    }
}

/// The files each stage of a scene reads, from the store as it is now: one listing of the
/// scene's folder and a look at the dataset's text embeddings.
pub async fn scene_listing(
    store: &Store,
    dataset: &DatasetName,
    scene: &SceneName,
) -> Result<SceneListing, StoreError> {
    let folder = dataset_file_key(dataset, scene, "");
    let folder = folder.trim_end_matches('/');
    let mut listing = SceneListing::default();
    for object in store.list(folder).await? {
        let key = object.location.as_ref();
        let relative = key
            .strip_prefix(folder)
            .unwrap_or(key)
            .trim_start_matches('/');
        let files = match reader(relative) {
            Stage::Lift => &mut listing.lift,
            Stage::Evaluate => &mut listing.evaluate,
            _ => &mut listing.ingest,
        };
        files.push(dataset_file(relative, &object));
    }
    let texts = text_embeddings_key(dataset);
    if let Some(object) = store.head(&texts).await? {
        listing
            .evaluate
            .push(dataset_file("../text_embeddings.parquet", &object));
    }
    Ok(listing)
}

/// The digests of the files each stage of a scene reads, from the store as it is now.
pub async fn scene_files(
    store: &Store,
    dataset: &DatasetName,
    scene: &SceneName,
) -> Result<SceneFiles, StoreError> {
    Ok(scene_listing(store, dataset, scene).await?.digests())
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytes::Bytes;

    #[tokio::test]
    async fn each_stage_sees_a_change_of_its_own_files_only() {
        let store = Store::open("memory://").unwrap();
        let dataset = DatasetName::new("d").unwrap();
        let scene = SceneName::new("s").unwrap();
        let put = |relative: &str, bytes: &'static [u8]| {
            let store = store.clone();
            let key = dataset_file_key(&dataset, &scene, relative);
            async move { store.put(&key, Bytes::from_static(bytes)).await.unwrap() }
        };
        put("point_cloud.ply", b"ply").await;
        put("test.txt", b"frame_00002\n").await;
        put("language_features/frame_00001_f.npy", b"f").await;
        put("label/frame_00002.json", b"{}").await;
        let first = scene_files(&store, &dataset, &scene).await.unwrap();
        assert_eq!(first, scene_files(&store, &dataset, &scene).await.unwrap());
        put("test.txt", b"frame_00003\n").await;
        let second = scene_files(&store, &dataset, &scene).await.unwrap();
        assert_ne!(first.ingest, second.ingest);
        assert_eq!(
            (&first.lift, &first.evaluate),
            (&second.lift, &second.evaluate)
        );
        put("language_features/frame_00001_f.npy", b"g").await;
        let third = scene_files(&store, &dataset, &scene).await.unwrap();
        assert_ne!(second.lift, third.lift);
        assert_eq!(
            (&second.ingest, &second.evaluate),
            (&third.ingest, &third.evaluate)
        );
        store
            .put(&text_embeddings_key(&dataset), Bytes::from_static(b"PAR1"))
            .await
            .unwrap();
        let fourth = scene_files(&store, &dataset, &scene).await.unwrap();
        assert_ne!(third.evaluate, fourth.evaluate);
        assert_eq!((&third.ingest, &third.lift), (&fourth.ingest, &fourth.lift));
        // Another scene's files are not this scene's.
        let other = SceneName::new("s2").unwrap();
        store
            .put(
                &dataset_file_key(&dataset, &other, "point_cloud.ply"),
                Bytes::from_static(b"ply"),
            )
            .await
            .unwrap();
        assert_eq!(fourth, scene_files(&store, &dataset, &scene).await.unwrap());
    }
}
