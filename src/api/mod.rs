//! Generated gRPC types for `firl.v1` (from proto/firl/v1) and the descriptor set that
//! server reflection serves.

#[allow(clippy::all, clippy::pedantic, missing_docs)]
pub mod v1 {
    tonic::include_proto!("firl.v1");
}

pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("firl_descriptor");
