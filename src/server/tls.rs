//! TLS for the data listener (rustls, ring provider): a certificate chain and a private key from
//! PEM files, read again on SIGHUP or when either file's modification time changes, so a renewed
//! certificate is served without a restart. New handshakes get the new certificate; a reload
//! that fails (a half-written file, a key that does not match) keeps the one being served.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, RwLock};
use std::time::SystemTime;

use tokio_rustls::rustls::crypto::{ring, CryptoProvider};
use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::rustls::server::{ClientHello, ResolvesServerCert};
use tokio_rustls::rustls::sign::CertifiedKey;
use tokio_rustls::rustls::ServerConfig;
use tokio_rustls::TlsAcceptor;

#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("{path}: {message}")]
    File { path: String, message: String },
    #[error("{cert} and {key}: {message}")]
    Pair { cert: String, key: String, message: String },
}

/// The certificate and key files, and what was read from them last.
pub struct Tls {
    resolver: Arc<Current>,
    acceptor: TlsAcceptor,
}

#[derive(Debug)]
struct Current {
    cert_path: PathBuf,
    key_path: PathBuf,
    provider: Arc<CryptoProvider>,
    key: RwLock<Arc<CertifiedKey>>,
    /// The files' modification times when last read.
    stamps: Mutex<(Option<SystemTime>, Option<SystemTime>)>,
}

impl ResolvesServerCert for Current {
    fn resolve(&self, _hello: ClientHello<'_>) -> Option<Arc<CertifiedKey>> {
        Some(self.key.read().unwrap_or_else(std::sync::PoisonError::into_inner).clone())
    }
}

fn modified(path: &Path) -> Option<SystemTime> {
    std::fs::metadata(path).and_then(|m| m.modified()).ok()
}

impl Current {
    fn read(&self) -> Result<Arc<CertifiedKey>, TlsError> {
        read_pair(&self.cert_path, &self.key_path, &self.provider)
    }

    fn stamps(&self) -> (Option<SystemTime>, Option<SystemTime>) {
        (modified(&self.cert_path), modified(&self.key_path))
    }
}

fn read_pair(cert_path: &Path, key_path: &Path, provider: &CryptoProvider) -> Result<Arc<CertifiedKey>, TlsError> {
    let file_error = |path: &Path, message: String| TlsError::File { path: path.display().to_string(), message };
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(cert_path)
        .and_then(|certs| certs.collect::<Result<_, _>>())
        .map_err(|e| file_error(cert_path, e.to_string()))?;
    if certs.is_empty() {
        return Err(file_error(cert_path, "no CERTIFICATE block".into()));
    }
    let key = PrivateKeyDer::from_pem_file(key_path).map_err(|e| file_error(key_path, e.to_string()))?;
    let key = CertifiedKey::from_der(certs, key, provider).map_err(|e| TlsError::Pair {
        cert: cert_path.display().to_string(),
        key: key_path.display().to_string(),
        message: e.to_string(),
    })?;
    Ok(Arc::new(key))
}

impl Tls {
    pub fn load(cert: &Path, key: &Path) -> Result<Tls, TlsError> {
        // ring rather than aws-lc-rs (which needs cmake to build); it lacks post-quantum key
        // exchange, which rustls marks by deprecating this constructor.
        #[allow(deprecated)]
        let provider = Arc::new(ring::default_provider());
        let stamps = (modified(cert), modified(key));
        let resolver = Arc::new(Current {
            cert_path: cert.to_path_buf(),
            key_path: key.to_path_buf(),
            key: RwLock::new(read_pair(cert, key, &provider)?),
            provider: provider.clone(),
            stamps: Mutex::new(stamps),
        });
        let mut config = ServerConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()
            .map_err(|e| TlsError::File { path: cert.display().to_string(), message: e.to_string() })?
            .with_no_client_auth()
            .with_cert_resolver(resolver.clone());
        config.alpn_protocols = vec![b"http/1.1".to_vec()];
        Ok(Tls { resolver, acceptor: TlsAcceptor::from(Arc::new(config)) })
    }

    pub fn acceptor(&self) -> &TlsAcceptor {
        &self.acceptor
    }

    /// Reads both files again and serves them from the next handshake on.
    pub fn reload(&self) -> Result<(), TlsError> {
        let current = &self.resolver;
        let stamps = current.stamps();
        let key = current.read()?;
        *current.key.write().unwrap_or_else(std::sync::PoisonError::into_inner) = key;
        *current.stamps.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = stamps;
        Ok(())
    }

    /// Reloads if either file changed since it was last read; `Ok(true)` when it did.
    pub fn reload_if_changed(&self) -> Result<bool, TlsError> {
        let now = self.resolver.stamps();
        let last = *self.resolver.stamps.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if now == last {
            return Ok(false);
        }
        match self.reload() {
            Ok(()) => Ok(true),
            Err(e) => {
                // Not again until the files change once more.
                *self.resolver.stamps.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = now;
                Err(e)
            }
        }
    }
}
