/* The studio server's HTTP API (routes in stableds/app/studio/server.py).
 *
 * Every request carries this launch's token, which the server put into the page
 * (<meta name="stableds-token">); the server refuses API requests without it. */

const TOKEN = document.querySelector('meta[name="stableds-token"]').content;

async function request(path, options = {}) {
  const headers = { ...(options.headers || {}), "X-Stableds-Token": TOKEN };
  try {
    return await fetch(path, { ...options, headers });
  } catch (err) {
    throw new Error("cannot reach the studio server — is 'stableds studio' still running?");
  }
}

function failure(response, data) {
  const err = new Error(data && data.error ? data.error : `HTTP ${response.status}`);
  err.data = data;
  return err;
}

/* The JSON answer of a request; an Error with the server's message (and .data) otherwise. */
export async function api(path, options = {}) {
  const response = await request(path, options);
  const type = response.headers.get("Content-Type") || "";
  const data = type.includes("application/json") ? await response.json() : null;
  if (!response.ok) throw failure(response, data);
  return data;
}

const jsonBody = (body) => ({
  method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body),
});

export const postJSON = (path, body) => api(path, jsonBody(body));

/* POST JSON and get a file back (a Blob). */
export async function postForBlob(path, body) {
  const response = await request(path, jsonBody(body));
  if (!response.ok) throw failure(response, await response.json().catch(() => ({})));
  return response.blob();
}
