//! What a stage reads of a dataset's files, as a digest: one listing of the scene's folder,
//! each object's key, size and ETag (a local store's ETag changes with the file's inode,
//! modification time and size; an S3 one with its content), hashed per stage. The plan puts
//! the digests in the stages' cache keys ([`nrgs_schemas::plan::SceneFiles`]), so a replaced
//! input is a new artifact instead of a stale cache hit, and a worker refuses to run a job
//! whose files changed after it was planned.

use crate::{Store, StoreError};
use nrgs_schemas::artifact::{dataset_file_key, text_embeddings_key};
use nrgs_schemas::plan::SceneFiles;
use nrgs_schemas::{DatasetName, SceneName, Stage};
use object_store::ObjectMeta;
use sha2::{Digest, Sha256};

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

/// One line of a digest: the key, the size and the ETag (or the modification time where the
/// store has no ETag).
fn line(key: &str, object: &ObjectMeta) -> String {
    let version = object
        .e_tag
        .clone()
        .unwrap_or_else(|| object.last_modified.timestamp_millis().to_string());
    format!("{key}\t{}\t{version}\n", object.size)
}

fn digest(lines: &[String]) -> String {
    let mut hasher = Sha256::new();
    for line in lines {
        hasher.update(line.as_bytes());
    }
    hex::encode(hasher.finalize())
}

/// The digests of the files each stage of a scene reads, from the store as it is now.
pub async fn scene_files(
    store: &Store,
    dataset: &DatasetName,
    scene: &SceneName,
) -> Result<SceneFiles, StoreError> {
    let folder = dataset_file_key(dataset, scene, "");
    let folder = folder.trim_end_matches('/');
    let (mut ingest, mut lift, mut evaluate) = (Vec::new(), Vec::new(), Vec::new());
    for object in store.list(folder).await? {
        let key = object.location.as_ref();
        let relative = key
            .strip_prefix(folder)
            .unwrap_or(key)
            .trim_start_matches('/');
        let lines = match reader(relative) {
            Stage::Lift => &mut lift,
            Stage::Evaluate => &mut evaluate,
            _ => &mut ingest,
        };
        lines.push(line(relative, &object));
    }
    let texts = text_embeddings_key(dataset);
    if let Some(object) = store.head(&texts).await? {
        evaluate.push(line("../text_embeddings.parquet", &object));
    }
    Ok(SceneFiles {
        ingest: Some(digest(&ingest)),
        lift: Some(digest(&lift)),
        evaluate: Some(digest(&evaluate)),
    })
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
