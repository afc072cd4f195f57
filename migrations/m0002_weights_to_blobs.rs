//! Schema 2: skill weights leave sled. Large values amplify badly in sled, so weights move to
//! content-addressed files under `blobs/` and the version record keeps only their digest.
//! Records written by schema 1 carry `weights_inline` (base64-free: a JSON array of bytes);
//! this step writes each one to the blob store and drops the inline copy.

pub const DESCRIPTION: &str = "move inline skill weights into the content-addressed blob store";

pub fn apply(db: &sled::Db, blobs: &crate::store::BlobStore) -> anyhow::Result<()> {
    let versions = db.open_tree("versions")?;
    for entry in versions.iter() {
        let (key, value) = entry?;
        let mut record: serde_json::Value = serde_json::from_slice(&value)?;
        let Some(inline) = record.get("weights_inline").cloned() else {
            continue;
        };
        let bytes: Vec<u8> = serde_json::from_value(inline)?;
        let digest = blobs.put(&bytes)?;
        let obj = record.as_object_mut().expect("version records are objects");
        obj.remove("weights_inline");
        obj.insert("weights_sha256".into(), digest.into());
        obj.insert("weights_bytes".into(), (bytes.len() as u64).into());
        obj.insert("v".into(), 2.into());
        versions.insert(key, serde_json::to_vec(&record)?)?;
    }
    Ok(())
}
