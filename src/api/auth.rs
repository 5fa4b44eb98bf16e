//! Bearer-token authentication with `admin` and `robot` scopes on both protocols (docs/design.md §5.3).
//!
//! Tokens come from configuration. A presented token is compared with every configured token in
//! constant time (`subtle`), and the comparison's duration depends only on the configured tokens,
//! never on how much of a guess was right. Tokens are never logged: no function here formats one,
//! and `TokenSet`'s `Debug` prints only counts.
use std::fmt;
use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::header::AUTHORIZATION;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use subtle::{Choice, ConstantTimeEq};
use thiserror::Error;

use super::error::ApiError;

/// What a token may do. `Admin` covers everything `Robot` may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scope {
    /// Datasets, jobs, policies and queries.
    Admin,
    /// Action queries only (REST `/action`, gRPC `Planner`).
    Robot,
}

impl Scope {
    /// The scope's name as used in configuration and error bodies.
    pub fn name(self) -> &'static str {
        match self {
            Scope::Admin => "admin",
            Scope::Robot => "robot",
        }
    }

    /// Does a token holding `self` satisfy an operation that needs `needed`?
    pub fn covers(self, needed: Scope) -> bool {
        matches!(
            (self, needed),
            (Scope::Admin, _) | (Scope::Robot, Scope::Robot)
        )
    }
}

/// A token configuration that cannot be used.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum AuthConfigError {
    /// No tokens were configured and `--insecure-no-auth` was not given.
    #[error("no tokens configured: pass --admin-token/--robot-token, or --insecure-no-auth for local use")]
    NoTokens,
    /// A configured token is shorter than the minimum length.
    #[error("a configured {scope} token is shorter than {min} characters")]
    TooShort {
        /// The scope of the short token.
        scope: &'static str,
        /// The minimum length.
        min: usize,
    },
    /// The same token was configured for both scopes.
    #[error("the same token is configured for both scopes")]
    Ambiguous,
}

/// The minimum configured token length; shorter secrets are guessable.
pub const MIN_TOKEN_LEN: usize = 16;

/// The configured tokens, or the explicit decision to run without authentication.
#[derive(Clone)]
pub struct TokenSet {
    tokens: Arc<Vec<(Vec<u8>, Scope)>>,
    insecure: bool,
}

impl fmt::Debug for TokenSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TokenSet")
            .field("tokens", &self.tokens.len())
            .field("insecure", &self.insecure)
            .finish()
    }
}

impl TokenSet {
    /// Tokens for the two scopes; at least one token overall, each at least `MIN_TOKEN_LEN` long.
    pub fn new(admin: &[String], robot: &[String]) -> Result<Self, AuthConfigError> {
        let mut tokens = Vec::with_capacity(admin.len() + robot.len());
        for (list, scope) in [(admin, Scope::Admin), (robot, Scope::Robot)] {
            for t in list {
                if t.len() < MIN_TOKEN_LEN {
                    return Err(AuthConfigError::TooShort {
                        scope: scope.name(),
                        min: MIN_TOKEN_LEN,
                    });
                }
                tokens.push((t.as_bytes().to_vec(), scope));
            }
        }
        if tokens.is_empty() {
            return Err(AuthConfigError::NoTokens);
        }
        if admin.iter().any(|a| robot.contains(a)) {
            return Err(AuthConfigError::Ambiguous);
        }
        Ok(Self {
            tokens: Arc::new(tokens),
            insecure: false,
        })
    }

    /// Accept every request as admin (`--insecure-no-auth`, local use only).
    pub fn insecure() -> Self {
        Self {
            tokens: Arc::new(Vec::new()),
            insecure: true,
        }
    }

    /// The scope of a presented secret, if it matches a configured token.
    ///
    /// Every configured token is compared, with no early exit, so the time taken does not say which
    /// token (if any) matched.
    fn scope_of(&self, presented: &[u8]) -> Option<Scope> {
        let mut admin = Choice::from(0);
        let mut robot = Choice::from(0);
        for (secret, scope) in self.tokens.iter() {
            let eq = ct_eq_fixed(presented, secret);
            match scope {
                Scope::Admin => admin |= eq,
                Scope::Robot => robot |= eq,
            }
        }
        if bool::from(admin) {
            Some(Scope::Admin)
        } else if bool::from(robot) {
            Some(Scope::Robot)
        } else {
            None
        }
    }

    /// Check an `authorization` header value (`Bearer <token>`) against the needed scope.
    pub fn authorize(&self, header: Option<&[u8]>, needed: Scope) -> Result<Scope, ApiError> {
        if self.insecure {
            return Ok(Scope::Admin);
        }
        let secret = header
            .and_then(bearer_secret)
            .ok_or(ApiError::Unauthenticated)?;
        let scope = self.scope_of(secret).ok_or(ApiError::Unauthenticated)?;
        if scope.covers(needed) {
            Ok(scope)
        } else {
            Err(ApiError::PermissionDenied {
                needed: needed.name(),
            })
        }
    }

    /// A tonic interceptor that requires `needed` on every call of the service it wraps and puts
    /// the granted [`Scope`] into the request's extensions, for methods that need more.
    pub fn interceptor(
        &self,
        needed: Scope,
    ) -> impl FnMut(tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> + Clone {
        let tokens = self.clone();
        move |mut req: tonic::Request<()>| {
            let header = req.metadata().get("authorization").map(|v| v.as_bytes());
            let granted = tokens.authorize(header, needed)?;
            req.extensions_mut().insert(granted);
            Ok(req)
        }
    }
}

/// Inside an RPC: require that the interceptor granted at least `needed`.
pub fn require_granted<T>(req: &tonic::Request<T>, needed: Scope) -> Result<(), ApiError> {
    match req.extensions().get::<Scope>() {
        Some(granted) if granted.covers(needed) => Ok(()),
        Some(_) => Err(ApiError::PermissionDenied {
            needed: needed.name(),
        }),
        // No interceptor ran: the service was mounted without auth, which `serve` never does.
        None => Err(ApiError::Unauthenticated),
    }
}

/// The secret of a `Bearer <secret>` header value (scheme case-insensitive, RFC 7235).
fn bearer_secret(value: &[u8]) -> Option<&[u8]> {
    const SCHEME: &[u8] = b"bearer ";
    if value.len() <= SCHEME.len() || !value[..SCHEME.len()].eq_ignore_ascii_case(SCHEME) {
        return None;
    }
    let secret = value[SCHEME.len()..].trim_ascii();
    (!secret.is_empty()).then_some(secret)
}

/// Constant-time equality whose duration depends only on `secret`'s length.
///
/// `subtle`'s slice comparison returns early on a length mismatch; here the presented bytes are
/// read at the secret's length (padding with zeros) and the length check is folded in at the end.
fn ct_eq_fixed(presented: &[u8], secret: &[u8]) -> Choice {
    let mut acc = Choice::from(1);
    for (i, s) in secret.iter().enumerate() {
        let p = presented.get(i).copied().unwrap_or(0);
        acc &= p.ct_eq(s);
    }
    acc & (presented.len() as u64).ct_eq(&(secret.len() as u64))
}

/// The state of the REST auth layer: the tokens and the scope the wrapped routes need.
#[derive(Clone, Debug)]
pub struct RouteAuth {
    /// The configured tokens.
    pub tokens: TokenSet,
    /// The scope every route under this layer needs.
    pub needed: Scope,
}

/// axum middleware: reject the request with 401/403 unless its token covers the routes' scope.
pub async fn require_scope(State(auth): State<RouteAuth>, req: Request, next: Next) -> Response {
    let header = req.headers().get(AUTHORIZATION).map(|v| v.as_bytes());
    match auth.tokens.authorize(header, auth.needed) {
        Ok(_) => next.run(req).await,
        Err(e) => e.into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set() -> TokenSet {
        TokenSet::new(
            &["admin-secret-0123456789".into()],
            &["robot-secret-0123456789".into()],
        )
        .unwrap()
    }

    #[test]
    fn scopes_and_failures() {
        let t = set();
        let admin = Some(&b"Bearer admin-secret-0123456789"[..]);
        let robot = Some(&b"bearer robot-secret-0123456789"[..]);
        assert_eq!(t.authorize(admin, Scope::Admin).unwrap(), Scope::Admin);
        assert_eq!(t.authorize(admin, Scope::Robot).unwrap(), Scope::Admin);
        assert_eq!(t.authorize(robot, Scope::Robot).unwrap(), Scope::Robot);
        assert!(matches!(
            t.authorize(robot, Scope::Admin),
            Err(ApiError::PermissionDenied { needed: "admin" })
        ));
        assert!(matches!(
            t.authorize(None, Scope::Robot),
            Err(ApiError::Unauthenticated)
        ));
        // A prefix of a real token, a longer string and another scheme are all rejected.
        for bad in [
            &b"Bearer admin-secret-012345678"[..],
            b"Bearer admin-secret-0123456789x",
            b"Basic admin-secret-0123456789",
            b"Bearer ",
        ] {
            assert!(matches!(
                t.authorize(Some(bad), Scope::Robot),
                Err(ApiError::Unauthenticated)
            ));
        }
    }

    #[test]
    fn configuration_rules() {
        assert_eq!(
            TokenSet::new(&[], &[]).unwrap_err(),
            AuthConfigError::NoTokens
        );
        assert!(matches!(
            TokenSet::new(&["short".into()], &[]),
            Err(AuthConfigError::TooShort { .. })
        ));
        let same = "same-secret-0123456789".to_string();
        assert_eq!(
            TokenSet::new(std::slice::from_ref(&same), std::slice::from_ref(&same)).unwrap_err(),
            AuthConfigError::Ambiguous
        );
        assert!(!format!("{:?}", set()).contains("secret"));
    }
}
