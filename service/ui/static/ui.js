// skillmatch pages: the version page's verify button, and the token fields of forms that
// write (remembered for this tab only, in sessionStorage).
"use strict";
(function () {
  const KEY = "skillmatch-token";
  document.querySelectorAll("input[data-token]").forEach(function (input) {
    const saved = window.sessionStorage.getItem(KEY);
    if (saved && !input.value) input.value = saved;
    input.form.addEventListener("submit", function () {
      if (input.value) window.sessionStorage.setItem(KEY, input.value);
    });
  });

  const verify = document.getElementById("verify");
  if (verify) {
    verify.addEventListener("click", async function () {
      const out = document.getElementById("verify-result");
      out.className = "";
      out.textContent = "checking…";
      verify.disabled = true;
      try {
        const r = await fetch(verify.dataset.url, { headers: { accept: "application/json" } });
        const body = await r.json();
        if (r.ok && body.ok) {
          out.className = "ok";
          out.textContent = "✓ all " + body.files + " files match their sha256";
        } else {
          out.className = "bad";
          out.textContent = "✗ " + ((body.error && body.error.message) || r.statusText);
        }
      } catch (e) {
        out.className = "bad";
        out.textContent = "✗ " + e;
      } finally {
        verify.disabled = false;
      }
    });
  }
})();
