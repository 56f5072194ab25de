// Form errors: each 422's items shown beside the field they name (loc), the rest above the button.
import { ApiError } from "/js/api.js";

export function fieldErrorSpans(form) {
  form.querySelectorAll("[name]").forEach((el) => {
    if (!el.parentElement.querySelector(".field-error")) el.insertAdjacentHTML("afterend", `<span class="field-error" data-error-for="${el.name}"></span>`);
  });
}

export function showFieldErrors(form, err) {
  form.querySelectorAll(".field-error").forEach((s) => (s.textContent = ""));
  const box = form.querySelector(".form-error");
  box.textContent = "";
  if (!(err instanceof ApiError)) { box.textContent = String(err); return; }
  const errors = err.fieldErrors();
  for (const [field, msg] of Object.entries(errors)) {
    const span = form.querySelector(`[data-error-for="${field}"]`);
    if (span) span.textContent = msg; else box.textContent += `${field}: ${msg} `;
  }
  if (!Object.keys(errors).length) box.textContent = err.message;
}
