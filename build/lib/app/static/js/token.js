/* The operator token travels in the URL fragment (/#token=...), never in the query string (that
 * reaches access logs). It is read once, kept in this browser's storage and removed from the
 * address bar and the history. */

/** The token from the fragment if there is one (then stored), else the stored one. */
export function takeTokenFromUrl(storageKey) {
  const fragment = new URLSearchParams(location.hash.replace(/^#/, ""));
  const token = fragment.get("token");
  if (!token) return { token: load(storageKey), fromUrl: false };
  store(storageKey, token);
  fragment.delete("token");
  const rest = fragment.toString();
  history.replaceState(null, "", location.pathname + location.search + (rest ? `#${rest}` : ""));
  return { token, fromUrl: true };
}

export function store(storageKey, token) {
  try {
    localStorage.setItem(storageKey, token);
  } catch (_) {
    /* private mode: the token lives in the field only */
  }
}

function load(storageKey) {
  try {
    return localStorage.getItem(storageKey) || "";
  } catch (_) {
    return "";
  }
}
