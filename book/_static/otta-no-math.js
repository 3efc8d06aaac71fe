// The otta book ships no MathJax: Sphinx's default loads it from a CDN and no request may leave the machine.
// Sphinx adds this file only to a page that has equations; such a page shows its TeX source as written.
