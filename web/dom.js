// DOM writes the page's modules share.

// Put `text` in `el` only when it differs: each write restyles and lays the page out again,
// and the panels refresh many times a second with mostly the same texts.
export function writeText(el, text) {
  if (el.textContent !== text) el.textContent = text;
}
