//! Access control: who may call which RPC.
//!
//! Every firl.v1 method has a minimum [`Role`] in one table, [`METHOD_ROLES`]; a tower layer
//! in front of all services ([`AuthLayer`]) reads the `authorization: Bearer <token>` header,
//! finds the token's role in the tokens file ([`super::tokens`]) and refuses the call before
//! it reaches a handler: UNAUTHENTICATED for a missing, malformed or unknown token,
//! PERMISSION_DENIED for a known token whose role is too low. gRPC health and server
//! reflection stay open (load balancers probe the one, `grpcurl list` reads the public API
//! from the other). A method missing from the table is refused to everyone, and a unit test
//! keeps the table equal to the proto's methods, so a new RPC cannot ship unprotected.

pub use super::tokens::Role;
use super::tokens::{TokenEntry, Tokens};
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use tonic::Status;
use tonic::codegen::http;

/// Every firl.v1 RPC by its full path, with the least role that may call it.
pub const METHOD_ROLES: [(&str, Role); 29] = {
    use Role::{Instructor, Operator, Reader};
    [
        ("/firl.v1.Skills/PutSkill", Operator),
        ("/firl.v1.Skills/GetSkill", Reader),
        ("/firl.v1.Skills/ListSkills", Reader),
        ("/firl.v1.Skills/ListSkillVersions", Reader),
        ("/firl.v1.Skills/DeprecateSkillVersion", Operator),
        ("/firl.v1.Tasks/CreateTask", Instructor),
        ("/firl.v1.Tasks/GetTask", Reader),
        ("/firl.v1.Tasks/ListTasks", Reader),
        ("/firl.v1.Tasks/UpdatePool", Instructor),
        ("/firl.v1.Tasks/GetController", Reader),
        ("/firl.v1.Tasks/PromoteController", Instructor),
        ("/firl.v1.Tasks/RollbackController", Instructor),
        ("/firl.v1.Tasks/SetRollout", Instructor),
        ("/firl.v1.Tasks/SetFit", Instructor),
        ("/firl.v1.Tasks/GetTaskStats", Reader),
        ("/firl.v1.Demonstrations/UploadDemonstration", Instructor),
        ("/firl.v1.Demonstrations/ListDemonstrations", Reader),
        ("/firl.v1.Demonstrations/DeleteDemonstration", Instructor),
        ("/firl.v1.Fits/StartFit", Instructor),
        ("/firl.v1.Fits/GetJob", Reader),
        ("/firl.v1.Fits/ListJobs", Reader),
        ("/firl.v1.Fits/WatchJob", Reader),
        ("/firl.v1.Fits/CancelJob", Instructor),
        ("/firl.v1.Acting/Act", Reader),
        ("/firl.v1.Acting/ActBatch", Reader),
        ("/firl.v1.Acting/ActSkill", Reader),
        ("/firl.v1.Acting/ActStream", Reader),
        ("/firl.v1.Acting/ReportEpisode", Reader),
        ("/firl.v1.Acting/Ping", Reader),
    ]
};

/// Services anyone may call without a token.
pub const OPEN_SERVICES: [&str; 3] = [
    "grpc.health.v1.Health",
    "grpc.reflection.v1.ServerReflection",
    "grpc.reflection.v1alpha.ServerReflection",
];

/// The least role that may call `path` (`/package.Service/Method`); `None` for an open
/// service. A path in neither table needs a role no token has.
fn required(path: &str) -> Option<Result<Role, ()>> {
    let service = path.trim_start_matches('/').split('/').next().unwrap_or("");
    if OPEN_SERVICES.contains(&service) {
        return None;
    }
    Some(
        METHOD_ROLES
            .iter()
            .find(|(p, _)| *p == path)
            .map(|&(_, r)| r)
            .ok_or(()),
    )
}

/// Decides one call: `Ok` to let it through, or the status to refuse it with. Messages
/// never contain the presented token.
pub fn authorize(tokens: &Tokens, path: &str, headers: &http::HeaderMap) -> Result<(), Status> {
    let Some(need) = required(path) else {
        return Ok(());
    };
    let entry = authenticate(tokens, headers)?;
    match need {
        Ok(need) if entry.role >= need => Ok(()),
        Ok(need) => Err(Status::permission_denied(format!(
            "{path} needs role {need} or above; token {:?} has role {}",
            entry.label, entry.role
        ))),
        Err(()) => Err(Status::permission_denied(format!(
            "{path} is not in firl's access table, so no token may call it"
        ))),
    }
}

fn authenticate<'a>(
    tokens: &'a Tokens,
    headers: &http::HeaderMap,
) -> Result<&'a TokenEntry, Status> {
    let how = "send `authorization: Bearer <token>` (`firl token create` makes tokens)";
    let mut values = headers.get_all(http::header::AUTHORIZATION).iter();
    let (Some(value), None) = (values.next(), values.next()) else {
        return Err(Status::unauthenticated(format!(
            "authorization: missing or sent more than once; {how}"
        )));
    };
    let token = value
        .to_str()
        .ok()
        .and_then(|v| v.split_once(' '))
        .filter(|(scheme, _)| scheme.eq_ignore_ascii_case("bearer"))
        .map(|(_, t)| t.trim())
        .filter(|t| !t.is_empty())
        .ok_or_else(|| {
            Status::unauthenticated(format!("authorization: not a bearer token; {how}"))
        })?;
    tokens.find(token).ok_or_else(|| {
        Status::unauthenticated("authorization: unknown token (not in the server's tokens file)")
    })
}

/// Refuses to serve a non-loopback address without tokens unless `insecure` says so: with
/// no tokens anyone who can reach the port may delete demonstrations, repoint pools or
/// upload skills.
pub fn check_exposure(listen: SocketAddr, auth_on: bool, insecure: bool) -> anyhow::Result<()> {
    if !auth_on && !insecure && !listen.ip().is_loopback() {
        anyhow::bail!(
            "refusing to listen on {listen} without authentication: anyone who can reach it \
             could change the library. Set auth.tokens_file (FIRL_TOKENS_FILE, --tokens-file; \
             `firl token create` makes tokens), listen on a loopback address, or pass \
             --insecure (FIRL_INSECURE, auth.insecure) to accept any client"
        );
    }
    Ok(())
}

/// The tower layer that checks every request against the tokens (all pass when `None`:
/// auth off, allowed by [`check_exposure`]).
#[derive(Clone)]
pub struct AuthLayer {
    tokens: Option<Arc<Tokens>>,
}

impl AuthLayer {
    pub fn new(tokens: Option<Tokens>) -> AuthLayer {
        AuthLayer {
            tokens: tokens.map(Arc::new),
        }
    }
}

impl<S> tower_layer::Layer<S> for AuthLayer {
    type Service = AuthService<S>;

    fn layer(&self, inner: S) -> AuthService<S> {
        AuthService {
            inner,
            tokens: self.tokens.clone(),
        }
    }
}

#[derive(Clone)]
pub struct AuthService<S> {
    inner: S,
    tokens: Option<Arc<Tokens>>,
}

type BoxFuture<T, E> = Pin<Box<dyn Future<Output = Result<T, E>> + Send>>;

impl<S, B, R> tower_service::Service<http::Request<B>> for AuthService<S>
where
    S: tower_service::Service<http::Request<B>, Response = http::Response<R>>,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
    R: Default + Send + 'static,
{
    type Response = http::Response<R>;
    type Error = S::Error;
    type Future = BoxFuture<http::Response<R>, S::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), S::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<B>) -> Self::Future {
        if let Some(tokens) = &self.tokens {
            let path = req.uri().path();
            if let Err(status) = authorize(tokens, path, req.headers()) {
                tracing::info!(method = %path, code = ?status.code(), reason = %status.message(), "refused");
                return Box::pin(std::future::ready(Ok(status.into_http())));
            }
        }
        Box::pin(self.inner.call(req))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;
    use std::collections::BTreeSet;

    #[test]
    fn the_table_names_every_method_of_the_proto_once() {
        let set = prost_types::FileDescriptorSet::decode(crate::api::FILE_DESCRIPTOR_SET)
            .expect("the embedded descriptor set decodes");
        let mut proto = BTreeSet::new();
        for file in &set.file {
            for service in &file.service {
                for method in &service.method {
                    proto.insert(format!(
                        "/{}.{}/{}",
                        file.package(),
                        service.name(),
                        method.name()
                    ));
                }
            }
        }
        let table: Vec<&str> = METHOD_ROLES.iter().map(|(p, _)| *p).collect();
        let unique: BTreeSet<String> = table.iter().map(|s| s.to_string()).collect();
        assert_eq!(unique.len(), table.len(), "a method is listed twice");
        assert_eq!(
            unique, proto,
            "METHOD_ROLES must list exactly the proto's methods"
        );
        let services: BTreeSet<&str> = proto
            .iter()
            .map(|p| p.trim_start_matches('/').split('/').next().unwrap())
            .collect();
        assert_eq!(services, super::super::SERVICE_NAMES.into_iter().collect());
    }

    #[test]
    fn roles_are_ordered_and_open_services_need_no_token() {
        assert!(Role::Reader < Role::Instructor && Role::Instructor < Role::Operator);
        for r in Role::ALL {
            assert_eq!(Role::parse(r.name()), Some(r));
        }
        assert_eq!(required("/grpc.health.v1.Health/Check"), None);
        assert_eq!(
            required("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo"),
            None
        );
        assert_eq!(required("/firl.v1.Skills/NoSuchMethod"), Some(Err(())));
        assert_eq!(required("/firl.v1.Acting/Ping"), Some(Ok(Role::Reader)));
    }

    #[test]
    fn exposure_needs_auth_or_insecure_beyond_loopback() {
        let any: SocketAddr = "0.0.0.0:50051".parse().unwrap();
        let lo: SocketAddr = "127.0.0.1:50051".parse().unwrap();
        let lo6: SocketAddr = "[::1]:50051".parse().unwrap();
        let err = check_exposure(any, false, false).unwrap_err().to_string();
        assert!(
            err.contains("0.0.0.0:50051") && err.contains("--insecure"),
            "{err}"
        );
        check_exposure(any, true, false).unwrap();
        check_exposure(any, false, true).unwrap();
        check_exposure(lo, false, false).unwrap();
        check_exposure(lo6, false, false).unwrap();
    }
}
